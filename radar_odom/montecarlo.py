"""The paper's Monte Carlo cases A-E: sweep points, seeded trials, summaries, tables, figures.

A case is a list of sweep points; each point fixes the scene draw (number of targets,
share of moving ones, optionally a fixed velocity), the array and the SNR. One trial draws
a scene and a motion (:func:`~radar_odom.scene.draw_case_a`), simulates one raw frame
exactly (:func:`~radar_odom.simulate.simulate_frame`) and runs every requested estimator
on it. Trial ``k`` of point ``p`` takes all its randomness from
``SeedSequence([seed, p, k])``, so results do not depend on the number of workers, on
their order, on the number of trials or on which other points run.

Layout of this module: case definitions (:data:`CASES`), the trial, the executor
(:func:`map_trials`), the summaries, :func:`run_case`, then the writers (JSON, markdown,
figures).

References
----------
.. [1] S. Yuan, S. Zhu, F. Fioranelli, A. G. Yarovoy, "3-D Ego-Motion Estimation Using
   Multi-Channel FMCW Radar", IEEE Trans. Radar Systems, vol. 1, 2023, Section IV-A,
   Tables II-III, Figs. 4-7; docs/method.md section 7.1.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from radar_odom.array import ArrayGeometry
from radar_odom.egomotion.base import AXES, make_estimator
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.executor import Executor, LocalExecutor, worker_count
from radar_odom.frame import Frame
from radar_odom.metrics import block_nees, claims_rotation
from radar_odom.motion import ConstantTwistMotion
from radar_odom.radar import RadarConfig
from radar_odom.scene import draw_case_a
from radar_odom.simulate import SimulationConfig, simulate_frame

__all__ = [
    "SweepPoint",
    "MonteCarloCase",
    "CASES",
    "TrialSpec",
    "TrialRow",
    "run_trial",
    "map_trials",
    "AxisStats",
    "MethodSummary",
    "PointSummary",
    "summarize",
    "MonteCarloResult",
    "run_case",
    "write_outputs",
    "load_result",
    "source_digest",
    "format_table",
    "plot_result",
]

KMH_TO_MPS = 1.0 / 3.6
"""One km/h in m/s."""
DEFAULT_SNR_DB = 20.0
"""Per-sample SNR of cases A-D [dB]."""
DEFAULT_ARRAY_SIZE = 8
"""Elements per side of the paper's default 8 x 8 URA."""
SweepKey = Literal["none", "moving_fraction", "array_size", "n_targets", "snr_db"]


# -- case definitions ----------------------------------------------------------------------


@dataclass(frozen=True)
class SweepPoint:
    """One setting of a Monte Carlo case: scene draw, array and noise."""

    label: str
    """Name of the point, used to select it (``points=["10%"]``) and in the outputs."""
    n_targets: int
    """Number of scatterers drawn."""
    moving_fraction: float = 0.0
    """Share of the scatterers that move along their line of sight, in [0, 1]."""
    velocity_mps: tuple[float, float, float] | None = None
    """Fixed radar velocity (vx, vy, vz) [m/s] replacing the drawn one (the rates are still
    drawn); None keeps the drawn velocity."""
    array_size: int = DEFAULT_ARRAY_SIZE
    """Elements per side of the square virtual URA (``ArrayGeometry.ura(n, n)``)."""
    snr_db: float = DEFAULT_SNR_DB
    """Per-sample SNR [dB] (see :class:`~radar_odom.simulate.SimulationConfig`)."""
    value: float | None = None
    """Position of the point on its case's sweep axis (for the figures); None: off the sweep
    (case D's extreme point)."""

    def __post_init__(self) -> None:
        if not isinstance(self.label, str) or not self.label:
            raise ConfigError(f"SweepPoint.label must be a non-empty string, got {self.label!r}")
        if isinstance(self.n_targets, bool) or not isinstance(self.n_targets, (int, np.integer)) or self.n_targets < 1:
            raise ConfigError(f"SweepPoint.n_targets must be a positive integer, got {self.n_targets!r}")
        if not 0.0 <= self.moving_fraction <= 1.0:
            raise ConfigError(f"SweepPoint.moving_fraction must be in [0, 1], got {self.moving_fraction!r}")
        if self.velocity_mps is not None and (
            len(self.velocity_mps) != 3 or not all(math.isfinite(x) for x in self.velocity_mps)
        ):
            raise ConfigError(f"SweepPoint.velocity_mps must be 3 finite numbers or None, got {self.velocity_mps!r}")
        if isinstance(self.array_size, bool) or not isinstance(self.array_size, int) or self.array_size < 2:
            raise ConfigError(f"SweepPoint.array_size must be an integer >= 2, got {self.array_size!r}")
        if not math.isfinite(self.snr_db):
            raise ConfigError(f"SweepPoint.snr_db must be finite, got {self.snr_db!r}")

    def array(self, radar: RadarConfig) -> ArrayGeometry:
        """The point's ``array_size`` x ``array_size`` URA at half the wavelength of ``radar``."""
        return ArrayGeometry.ura(self.array_size, self.array_size, radar=radar)

    def settings(self) -> dict[str, Any]:
        """JSON-ready description of the point."""
        return {
            "label": self.label,
            "n_targets": int(self.n_targets),
            "moving_fraction": self.moving_fraction,
            "velocity_mps": None if self.velocity_mps is None else list(self.velocity_mps),
            "array": f"{self.array_size}x{self.array_size}",
            "n_virtual": self.array_size**2,
            "snr_db": self.snr_db,
        }


@dataclass(frozen=True)
class MonteCarloCase:
    """A named Monte Carlo case: its sweep points and how to present them."""

    name: str
    """Letter of the case (A-E)."""
    description: str
    """One line: what is varied and the paper's table or figure."""
    points: tuple[SweepPoint, ...]
    """The sweep points, in sweep order."""
    sweep: SweepKey = "none"
    """Which :class:`SweepPoint` field the case varies (``none`` for a single point)."""
    sweep_label: str = ""
    """Axis label of the sweep variable, with its unit, for tables and figures."""
    log_sweep: bool = False
    """Draw the sweep axis on a log scale."""
    radar: RadarConfig = field(default_factory=RadarConfig)
    """Radar of every point (paper Table I)."""

    def __post_init__(self) -> None:
        labels = [p.label for p in self.points]
        if not labels:
            raise ConfigError(f"MonteCarloCase {self.name!r} needs at least one point, got none")
        if len(set(labels)) != len(labels):
            raise ConfigError(f"MonteCarloCase {self.name!r}: point labels must be unique, got {labels}")

    @property
    def labels(self) -> tuple[str, ...]:
        """Labels of the points, in order."""
        return tuple(p.label for p in self.points)


def _build_cases() -> dict[str, MonteCarloCase]:
    fractions = (10, 20, 40, 60)
    arrays = (4, 6, 8, 12, 16)
    counts = (10, 20, 50, 100, 200, 500, 1000)
    snrs = (-5, 0, 5, 10, 15, 20)
    extreme_kmh = (18.0, 54.0, 7.2)
    cases = [
        MonteCarloCase(
            "A",
            "50 static targets, 8x8 URA, SNR 20 dB (Table II, Figs. 4-5)",
            (SweepPoint("A", 50),),
        ),
        MonteCarloCase(
            "B",
            "500 targets, 10-60 % of them moving (Table III)",
            tuple(SweepPoint(f"{f}%", 500, moving_fraction=f / 100, value=float(f)) for f in fractions),
            sweep="moving_fraction",
            sweep_label="moving targets [%]",
        ),
        MonteCarloCase(
            "C",
            "500 static targets, URA 4x4 to 16x16 (Fig. 6)",
            tuple(SweepPoint(f"{n}x{n}", 500, array_size=n, value=float(n)) for n in arrays),
            sweep="array_size",
            sweep_label="array size [elements per side]",
        ),
        MonteCarloCase(
            "D",
            "10-1000 static targets (Fig. 7), plus 10 000 targets at v = [18, 54, 7.2] km/h",
            tuple(SweepPoint(f"{n}", n, value=float(n)) for n in counts)
            + (SweepPoint("extreme", 10_000, velocity_mps=tuple(x * KMH_TO_MPS for x in extreme_kmh)),),
            sweep="n_targets",
            sweep_label="static targets",
            log_sweep=True,
        ),
        MonteCarloCase(
            "E",
            "50 static targets, SNR -5 to 20 dB",
            tuple(SweepPoint(f"{s}dB", 50, snr_db=float(s), value=float(s)) for s in snrs),
            sweep="snr_db",
            sweep_label="SNR per ADC sample [dB]",
        ),
    ]
    return {c.name: c for c in cases}


CASES: dict[str, MonteCarloCase] = _build_cases()
"""The paper's cases by name (A-E); see docs/method.md section 7.1."""


# -- one trial -----------------------------------------------------------------------------


@dataclass(frozen=True)
class TrialSpec:
    """Everything one trial needs; picklable, so it can be shipped to another process."""

    seed: int
    """Seed of the whole run."""
    point_index: int
    """Index of the point in its case's full list (not in the selection)."""
    trial_index: int
    """Index of the trial within the point."""
    point: SweepPoint
    """The point's settings."""
    radar: RadarConfig
    """The radar."""
    methods: tuple[str, ...]
    """Registered estimator names to run on the trial's frame."""

    def generators(self) -> tuple[np.random.Generator, np.random.Generator]:
        """(scene draw, noise) generators from ``SeedSequence([seed, point_index, trial_index])``."""
        draw_ss, noise_ss = np.random.SeedSequence([self.seed, self.point_index, self.trial_index]).spawn(2)
        return np.random.default_rng(draw_ss), np.random.default_rng(noise_ss)


@dataclass(frozen=True)
class TrialRow:
    """The outcome of one method on one trial."""

    point: str
    """Label of the sweep point."""
    point_index: int
    """Index of the point in its case's full list."""
    trial: int
    """Index of the trial within the point."""
    method: str
    """Registered estimator name."""
    valid: bool
    """Whether the estimator returned a valid estimate."""
    n_detections: int
    """Detections (range-Doppler cells) the estimator used."""
    truth: tuple[float, ...]
    """(6,) true (vx, vy, vz, wx, wy, wz) [m/s, rad/s]."""
    error: tuple[float, ...]
    """(6,) estimate - truth [m/s, rad/s]; NaN when invalid."""
    nees: float
    """Normalised estimation error squared ``e^T C^-1 e`` over the six components (expected
    6 for a consistent covariance); NaN when invalid or the covariance is singular."""
    time_s: float
    """Wall time of ``process_frame`` [s] (the only field that is not reproducible)."""
    reason: str = ""
    """Why the estimate is invalid (empty when valid)."""
    nees_velocity: float = math.nan
    """NEES of the velocity block alone (3 when consistent); NaN when invalid."""
    nees_rotation: float = math.nan
    """NEES of the rotation block (3 when consistent); NaN when the estimate does not claim its
    rotation (as :func:`radar_odom.metrics.rotation_nees` decides) or is invalid."""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict; NaN becomes None."""
        return {
            "point": self.point,
            "point_index": self.point_index,
            "trial": self.trial,
            "method": self.method,
            "valid": self.valid,
            "n_detections": self.n_detections,
            "truth": dict(zip(AXES, map(_finite_or_none, self.truth))),
            "error": dict(zip(AXES, map(_finite_or_none, self.error))),
            "nees": _finite_or_none(self.nees),
            "time_s": self.time_s,
            "reason": self.reason,
            "nees_velocity": _finite_or_none(self.nees_velocity),
            "nees_rotation": _finite_or_none(self.nees_rotation),
        }


CHI2_3_99 = 11.344866730144373
"""chi-square(3)'s 99 % point: a consistent 3-dof NEES exceeds it on 1 % of the trials."""

NOT_ESTIMATED_VARIANCE = 1e5
"""A component whose variance is at least this [SI units squared] is not estimated."""


def _nees(error: NDArray[np.float64], covariance: NDArray[np.float64]) -> float:
    """``e^T C^-1 e``; NaN when it cannot be formed."""
    if not (np.all(np.isfinite(error)) and np.all(np.isfinite(covariance))):
        return math.nan
    try:
        value = float(error @ np.linalg.solve(covariance, error))
    except np.linalg.LinAlgError:
        return math.nan
    return value if math.isfinite(value) and value >= 0 else math.nan


def simulate_trial(spec: TrialSpec) -> tuple[Frame, ConstantTwistMotion]:
    """The raw frame of one trial and the radar's true motion (deterministic in ``spec``)."""
    draw_rng, noise_rng = spec.generators()
    point = spec.point
    draw = draw_case_a(draw_rng, n_targets=int(point.n_targets), moving_fraction=point.moving_fraction)
    motion = draw.motion
    if point.velocity_mps is not None:  # fixed velocity, drawn rates (case D extreme)
        motion = ConstantTwistMotion(np.array(point.velocity_mps), motion.angular_velocity_radps)
    frame = simulate_frame(
        draw.scatterers,
        motion,
        spec.radar,
        point.array(spec.radar),
        config=SimulationConfig(snr_db=point.snr_db),
        rng=noise_rng,
    )
    return frame, motion


def run_trial(spec: TrialSpec) -> tuple[TrialRow, ...]:
    """Draw, simulate and estimate one trial; one row per method, in ``spec.methods`` order.

    An :class:`~radar_odom.errors.EstimationError` raised by an estimator makes its row
    invalid; any other exception propagates.
    """
    point = spec.point
    frame, motion = simulate_trial(spec)
    truth = motion.twist
    rows = []
    for name in spec.methods:
        estimator = make_estimator(name)
        t0 = time.perf_counter()
        try:
            result = estimator.process_frame(frame)
            reason = "" if result.valid else str(result.diagnostics.get("reason", "invalid"))
        except EstimationError as exc:
            result, reason = None, str(exc)
        elapsed = time.perf_counter() - t0
        if result is not None and result.valid:
            error = result.twist - truth
            # Components an estimator does not observe (Doppler-only methods' rotation) carry a
            # huge variance: they are not errors, and NEES counts the observed block only.
            observed = np.diag(result.covariance) < NOT_ESTIMATED_VARIANCE
            error[~observed] = np.nan
            nees = _nees(error[observed], result.covariance[np.ix_(observed, observed)])
            # As the evaluation's rows (radar_odom.metrics): the rotation block only when the
            # estimate claims it.
            nees_v = block_nees(result, truth, slice(0, 3))
            nees_w = block_nees(result, truth, slice(3, 6)) if claims_rotation(result) else math.nan
        else:
            error, nees, nees_v, nees_w = np.full(6, np.nan), math.nan, math.nan, math.nan
        rows.append(
            TrialRow(
                point.label,
                spec.point_index,
                spec.trial_index,
                name,
                bool(result is not None and result.valid),
                0 if result is None else int(result.n_detections),
                tuple(float(x) for x in truth),
                tuple(float(x) for x in error),
                nees,
                elapsed,
                reason,
                nees_v,
                nees_w,
            )
        )
    return tuple(rows)


# -- executor ------------------------------------------------------------------------------

S = TypeVar("S")
R = TypeVar("R")


def _worker_count(workers: int | None) -> int:
    if isinstance(workers, np.integer):
        workers = int(workers)
    return worker_count(workers)


def map_trials(
    fn: Callable[[S], R], specs: Iterable[S], workers: int | None = None, progress: bool = False
) -> list[R]:
    """Run ``fn`` on every spec on local processes; results in the order of ``specs``.

    Parameters
    ----------
    fn : callable
        A module-level (picklable) function of one spec.
    specs : iterable
        Picklable trial specifications.
    workers : int, optional
        Local processes (:class:`~radar_odom.executor.LocalExecutor`); default every core,
        1 runs in this process.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    list
        ``[fn(s) for s in specs]``; the first exception of a trial is re-raised.
    """
    return LocalExecutor(_worker_count(workers)).map(fn, specs, progress=progress, desc="trials")


# -- summaries -----------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisStats:
    """Error statistics of one component over the valid trials [m/s or rad/s]."""

    mean_abs: float
    """Mean absolute error."""
    var: float
    """Variance of the error (unbiased, ddof = 1; NaN with fewer than 2 valid trials) [unit^2]."""
    rmse: float
    """Root mean square error."""
    median_abs: float
    """Median absolute error."""


@dataclass(frozen=True)
class MethodSummary:
    """One method's statistics at one sweep point."""

    axes: Mapping[str, AxisStats]
    """Per component, keys ``vx, vy, vz`` [m/s] and ``wx, wy, wz`` [rad/s]."""
    n_valid: int
    """Trials with a valid estimate (the error statistics are over these)."""
    n_invalid: int
    """Trials without one (excluded from the error statistics)."""
    nees_mean: float
    """Mean NEES over valid trials with a usable covariance (6 when consistent)."""
    nees_median: float
    """Median NEES over the same trials."""
    time_median_s: float
    """Median estimation time over all trials [s]."""
    nees_velocity_mean: float = math.nan
    """Mean NEES of the velocity block over valid trials (3 when consistent)."""
    velocity_nees_above_99: float = math.nan
    """Share of those trials above chi-square(3)'s 99 % point (0.01 when consistent)."""
    nees_rotation_mean: float = math.nan
    """Mean NEES of the rotation block over the trials that claim it (NaN: none does)."""
    rotation_claimed_fraction: float = math.nan
    """Share of the valid trials that claim their rotation."""

    def to_json(self) -> dict[str, Any]:
        """``{"vx": {"mean_abs", "var", "rmse", "median_abs"}, ..., "n_valid", ...}``; NaN -> None."""
        out: dict[str, Any] = {
            axis: {k: _finite_or_none(v) for k, v in dataclasses.asdict(stats).items()}
            for axis, stats in self.axes.items()
        }
        out.update(
            n_valid=self.n_valid,
            n_invalid=self.n_invalid,
            nees_mean=_finite_or_none(self.nees_mean),
            nees_median=_finite_or_none(self.nees_median),
            time_median_s=_finite_or_none(self.time_median_s),
            nees_velocity_mean=_finite_or_none(self.nees_velocity_mean),
            velocity_nees_above_99=_finite_or_none(self.velocity_nees_above_99),
            nees_rotation_mean=_finite_or_none(self.nees_rotation_mean),
            rotation_claimed_fraction=_finite_or_none(self.rotation_claimed_fraction),
        )
        return out


@dataclass(frozen=True)
class PointSummary:
    """All methods' statistics at one sweep point."""

    label: str
    """Label of the point."""
    index: int
    """Index of the point in its case's full list."""
    settings: Mapping[str, Any]
    """JSON-ready settings of the point (:meth:`SweepPoint.settings`)."""
    value: float | None
    """Position on the sweep axis (None off the sweep)."""
    methods: Mapping[str, MethodSummary]
    """Statistics by method name."""


def _nan_if_none(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _summary_from_json(data: Mapping[str, Any]) -> MethodSummary:
    """Inverse of :meth:`MethodSummary.to_json` (None -> NaN)."""
    names = [f.name for f in dataclasses.fields(AxisStats)]
    axes = {axis: AxisStats(*(_nan_if_none(data[axis][name]) for name in names)) for axis in AXES}
    return MethodSummary(
        axes,
        int(data["n_valid"]),
        int(data["n_invalid"]),
        *(_nan_if_none(data[k]) for k in ("nees_mean", "nees_median", "time_median_s")),
        *(_nan_if_none(data.get(k)) for k in (
            "nees_velocity_mean", "velocity_nees_above_99", "nees_rotation_mean", "rotation_claimed_fraction"
        )),
    )


def _row_from_json(data: Mapping[str, Any]) -> TrialRow:
    """Inverse of :meth:`TrialRow.to_json` (None -> NaN)."""
    return TrialRow(
        data["point"],
        int(data["point_index"]),
        int(data["trial"]),
        data["method"],
        bool(data["valid"]),
        int(data["n_detections"]),
        tuple(_nan_if_none(data["truth"][a]) for a in AXES),
        tuple(_nan_if_none(data["error"][a]) for a in AXES),
        _nan_if_none(data["nees"]),
        float(data["time_s"]),
        data.get("reason", ""),
        _nan_if_none(data.get("nees_velocity")),
        _nan_if_none(data.get("nees_rotation")),
    )


def _median(values: NDArray[np.float64]) -> float:
    return float(np.median(values)) if values.size else math.nan


def summarize(rows: Sequence[TrialRow]) -> MethodSummary:
    """Statistics of one method's rows at one point; invalid rows are counted, not averaged.

    Notes
    -----
    Per component with errors ``e_k`` over the ``n`` valid trials: ``mean_abs = mean |e_k|``,
    ``var = sum (e_k - mean e)^2 / (n - 1)``, ``rmse = sqrt(mean e_k^2)``,
    ``median_abs = median |e_k|``; all NaN when ``n = 0`` or when the method does not
    estimate the component (its errors are NaN, see :data:`NOT_ESTIMATED_VARIANCE`).
    """
    valid = [r for r in rows if r.valid]
    errors = np.array([r.error for r in valid], dtype=np.float64).reshape(-1, 6)
    axes = {}
    for j, axis in enumerate(AXES):
        e = errors[:, j]
        e = e[np.isfinite(e)]  # NaN: the method does not estimate this component
        if e.size:
            axes[axis] = AxisStats(
                float(np.mean(np.abs(e))),
                float(np.var(e, ddof=1)) if e.size > 1 else math.nan,
                float(np.sqrt(np.mean(e**2))),
                float(np.median(np.abs(e))),
            )
        else:
            axes[axis] = AxisStats(math.nan, math.nan, math.nan, math.nan)
    nees = np.array([r.nees for r in valid], dtype=np.float64)
    nees = nees[np.isfinite(nees)]
    times = np.array([r.time_s for r in rows], dtype=np.float64)
    nees_v = np.array([r.nees_velocity for r in valid], dtype=np.float64)
    nees_v = nees_v[np.isfinite(nees_v)]
    nees_w = np.array([r.nees_rotation for r in valid], dtype=np.float64)
    claimed = np.isfinite(nees_w)
    return MethodSummary(
        axes,
        len(valid),
        len(rows) - len(valid),
        float(np.mean(nees)) if nees.size else math.nan,
        _median(nees),
        _median(times),
        float(np.mean(nees_v)) if nees_v.size else math.nan,
        float(np.mean(nees_v > CHI2_3_99)) if nees_v.size else math.nan,
        float(np.mean(nees_w[claimed])) if claimed.any() else math.nan,
        float(np.mean(claimed)) if valid else math.nan,
    )


# -- the run -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """A finished Monte Carlo run: settings, per-point summaries and every trial's row."""

    case: str
    """Name of the case (A-E)."""
    trials: int
    """Trials per point."""
    seed: int
    """Seed of the run."""
    methods: tuple[str, ...]
    """Estimator names, in the order given."""
    settings: Mapping[str, Any]
    """JSON-ready settings common to all points (radar, scene draw, estimator configs)."""
    points: tuple[PointSummary, ...]
    """Summaries of the points run, in sweep order."""
    rows: tuple[TrialRow, ...]
    """Every (point, trial, method) outcome, ordered by point, trial, method."""
    selected_points: tuple[str, ...] | None = None
    """The ``points`` restriction of the run (None: all points)."""
    n_targets_override: int | None = None
    """The ``n_targets`` override of the run (None: the case's own)."""

    @property
    def definition(self) -> MonteCarloCase:
        """The case definition from :data:`CASES`."""
        return CASES[self.case]

    @property
    def command(self) -> str:
        """The ``radar-odom montecarlo`` command line that reproduces this run."""
        parts = ["radar-odom montecarlo", self.case, f"--trials {self.trials}", f"--seed {self.seed}"]
        parts.append(f"--methods {','.join(self.methods)}")
        if self.selected_points is not None:
            parts.append(f"--points={','.join(self.selected_points)}")
        if self.n_targets_override is not None:
            parts.append(f"--targets {self.n_targets_override}")
        return " ".join(parts)

    def to_json(self) -> dict[str, Any]:
        """The content of ``results.json`` (see :func:`write_outputs`)."""
        out: dict[str, Any] = {
            "case": self.case,
            "trials": self.trials,
            "seed": self.seed,
            "command": self.command,
            "settings": _jsonable(self.settings),
        }
        points = [
            {
                "label": p.label,
                "settings": _jsonable(p.settings),
                "methods": {name: s.to_json() for name, s in p.methods.items()},
            }
            for p in self.points
        ]
        if len(self.definition.points) == 1:
            out["methods"] = points[0]["methods"]
        out["points"] = points
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any], rows: Sequence[TrialRow] = ()) -> MonteCarloResult:
        """Rebuild a run from the content of its ``results.json`` (:meth:`to_json`).

        Parameters
        ----------
        data : mapping
            The parsed ``results.json``.
        rows : sequence of TrialRow
            The run's trial rows (``trials.json``); none by default, which leaves the
            summaries, tables and sweep figures intact but the case-A figures empty.

        Returns
        -------
        MonteCarloResult
            ``from_json(r.to_json(), r.rows).to_json() == r.to_json()``. ``selected_points``
            is None when the file holds every point of its case; ``n_targets_override`` is
            set when the points' target counts differ from the case's.

        Raises
        ------
        DataFormatError
            A field is missing or has a wrong type, or the case or a point label is unknown.
        """
        try:
            case = data["case"]
            if case not in CASES:
                raise DataFormatError(f"results: case must be one of {', '.join(CASES)}, got {case!r}")
            definition = CASES[case]
            points = []
            for p in data["points"]:
                if p["label"] not in definition.labels:
                    raise DataFormatError(
                        f"results: unknown point {p['label']!r} for case {case}; expected some of: "
                        f"{', '.join(definition.labels)}"
                    )
                index = definition.labels.index(p["label"])
                methods = {name: _summary_from_json(s) for name, s in p["methods"].items()}
                value = definition.points[index].value
                points.append(PointSummary(p["label"], index, p["settings"], value, methods))
            labels = tuple(p.label for p in points)
            counts = {
                int(p.settings["n_targets"])
                for p in points
                if p.settings["n_targets"] != definition.points[p.index].n_targets
            }
            return cls(
                case,
                int(data["trials"]),
                int(data["seed"]),
                tuple(data["settings"]["methods"]),
                data["settings"],
                tuple(points),
                tuple(rows),
                None if labels == definition.labels else labels,
                counts.pop() if len(counts) == 1 else None,
            )
        except DataFormatError:
            raise
        except (KeyError, TypeError, ValueError) as exc:  # a field missing or of the wrong type
            detail = f"{type(exc).__name__}: {exc}"
            raise DataFormatError(f"results: not the layout of a results.json ({detail})") from None


def _select_points(case: MonteCarloCase, points: Sequence[str] | None) -> list[int]:
    if points is None:
        return list(range(len(case.points)))
    if isinstance(points, str):
        raise ConfigError(f"points must be a sequence of labels, e.g. [{points!r}], got the string {points!r}")
    wanted = list(points)
    if not wanted:
        raise ConfigError(f"points must name at least one of {', '.join(case.labels)} for case {case.name}, got none")
    unknown = [p for p in wanted if p not in case.labels]
    if unknown:
        raise ConfigError(
            f"unknown point(s) {', '.join(map(repr, unknown))} for case {case.name}; expected some of: "
            f"{', '.join(case.labels)}"
        )
    return [i for i, label in enumerate(case.labels) if label in wanted]


def _estimator_settings(methods: Sequence[str]) -> dict[str, Any]:
    """Each method's configuration (constructing it also checks that the name is registered)."""
    out: dict[str, Any] = {}
    for name in methods:
        estimator = make_estimator(name)  # ConfigError naming the registered ones
        config = getattr(estimator, "config", None)
        out[name] = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else None
    return out


def source_digest(exclude: tuple[str, ...] = ()) -> str:
    """SHA-256 over the package's Python sources (path and content), to tell code versions apart.

    Parameters
    ----------
    exclude : tuple of str
        Prefixes of package-relative paths to leave out (``"fusion/"``, ``"cli.py"``).

    Returns
    -------
    str
        Hex digest; it changes with any edit of any module of the installed package that is
        not excluded.
    """
    import hashlib

    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if not rel.startswith(exclude):
            digest.update(rel.encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _draw_settings() -> dict[str, Any]:
    """The scene-draw distributions (the defaults of :func:`draw_case_a`)."""
    params = inspect.signature(draw_case_a).parameters
    skip = {"rng", "n_targets", "moving_fraction"}
    return {k: p.default for k, p in params.items() if k not in skip}


def run_case(
    case: str,
    trials: int = 100,
    seed: int = 0,
    methods: Sequence[str] = ("yuan",),
    workers: int | None = None,
    points: Sequence[str] | None = None,
    progress: bool = False,
    n_targets: int | None = None,
    *,
    executor: Executor | None = None,
) -> MonteCarloResult:
    """Run a Monte Carlo case of the paper.

    Parameters
    ----------
    case : str
        Name in :data:`CASES` (``A`` to ``E``; lower case accepted).
    trials : int
        Trials per point (the paper: 100).
    seed : int
        Non-negative seed; trial ``k`` of point ``p`` uses ``SeedSequence([seed, p, k])``
        (``p`` the index in the case's full point list).
    methods : sequence of str
        Registered estimator names; all are checked before any trial runs.
    workers : int, optional
        Local processes (default ``os.cpu_count()``; 1: in this process).
    points : sequence of str, optional
        Labels of the points to run (e.g. ``["10%", "60%"]``); default all.
    progress : bool
        Show a progress bar over the trials.
    n_targets : int, optional
        Replace every point's number of targets (quick runs); not for case D, whose sweep
        variable it is (restrict ``points`` there instead).
    executor : Executor, optional
        Where the trials run (:mod:`radar_odom.executor`: local processes, Dask); default a
        :class:`~radar_odom.executor.LocalExecutor` with ``workers`` processes. The results
        do not depend on it.

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ConfigError
        Unknown case, point or method; ``trials < 1``; negative seed; bad ``workers`` or
        ``n_targets``.
    """
    key = case.upper() if isinstance(case, str) else case
    if key not in CASES:
        raise ConfigError(f"case must be one of {', '.join(CASES)}, got {case!r}")
    definition = CASES[key]
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or trials < 1:
        raise ConfigError(f"trials must be a positive integer, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(methods, str):
        raise ConfigError(f"methods must be a sequence of names, e.g. [{methods!r}], got the string {methods!r}")
    method_names = tuple(methods)
    if not method_names or len(set(method_names)) != len(method_names):
        raise ConfigError(f"methods must be distinct estimator names, at least one, got {list(method_names)}")
    _worker_count(workers)
    indices = _select_points(definition, points)
    if n_targets is not None:
        if isinstance(n_targets, bool) or not isinstance(n_targets, (int, np.integer)) or n_targets < 1:
            raise ConfigError(f"n_targets must be a positive integer or None, got {n_targets!r}")
        if definition.sweep == "n_targets":
            raise ConfigError(
                f"n_targets cannot be overridden in case {definition.name}, which sweeps it; "
                f"select points instead (one of {', '.join(definition.labels)})"
            )
    estimators = _estimator_settings(method_names)  # fails fast on unknown names

    sweep_points = {
        i: definition.points[i] if n_targets is None else dataclasses.replace(definition.points[i], n_targets=int(n_targets))
        for i in indices
    }
    specs = [
        TrialSpec(int(seed), i, k, sweep_points[i], definition.radar, method_names)
        for i in indices
        for k in range(int(trials))
    ]
    runner = executor if executor is not None else LocalExecutor(_worker_count(workers))
    outcomes = runner.map(run_trial, specs, progress=progress, desc="trials")
    rows = tuple(row for outcome in outcomes for row in outcome)

    summaries = []
    for i in indices:
        point = sweep_points[i]
        by_method = {name: summarize([r for r in rows if r.point_index == i and r.method == name]) for name in method_names}
        summaries.append(PointSummary(point.label, i, point.settings(), point.value, by_method))

    point_settings = [sweep_points[i].settings() for i in indices]
    common = {
        k: v for k, v in point_settings[0].items() if k != "label" and all(ps[k] == v for ps in point_settings)
    }
    settings = {
        "description": definition.description,
        "sweep": definition.sweep,
        "points": [sweep_points[i].label for i in indices],
        "methods": list(method_names),
        **common,
        "radar": dataclasses.asdict(definition.radar),
        "scene_draw": _draw_settings(),
        "estimators": estimators,
        "units": "errors in m/s (vx, vy, vz) and rad/s (wx, wy, wz); variances in their squares",
        "seeding": "trial k of point p: numpy SeedSequence([seed, p, k]).spawn(2) -> (scene draw, noise)",
    }
    from radar_odom import __version__

    settings["radar_odom_version"] = __version__
    settings["source_sha256"] = source_digest()
    return MonteCarloResult(
        key,
        int(trials),
        int(seed),
        method_names,
        settings,
        tuple(summaries),
        rows,
        None if points is None else tuple(sweep_points[i].label for i in indices),
        None if n_targets is None else int(n_targets),
    )


# -- outputs -------------------------------------------------------------------------------


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _jsonable(value: Any) -> Any:
    """Tuples to lists, numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _finite_or_none(float(value))
    return value


def _output_dir(out_dir: str | os.PathLike[str]) -> Path:
    path = Path(out_dir).expanduser()
    if path.exists() and not path.is_dir():
        raise ConfigError(f"output folder {path} is a file; expected a folder (or a new name)")
    if not path.resolve().parent.is_dir():
        raise ConfigError(f"output folder {path}: its parent {path.resolve().parent} does not exist")
    path.mkdir(exist_ok=True)
    return path


def write_outputs(result: MonteCarloResult, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write a run's results, trial rows, markdown table and figures into ``out_dir``.

    Files: ``results.json`` (:meth:`MonteCarloResult.to_json`; top-level ``methods`` for a
    single-point case), ``trials.json`` (list of :meth:`TrialRow.to_json` rows),
    ``table.md`` (:func:`format_table`) and the PNG figures of :func:`plot_result`.
    ``out_dir`` is created when missing; its parent must exist.

    Every file is written to a temporary name in ``out_dir`` and renamed into place
    (:mod:`radar_odom.atomic`): a failed write leaves the previous file as it was.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    ConfigError
        If ``out_dir`` is a file or its parent does not exist.
    OutputError
        If a file cannot be written (disk full, file-size limit, permissions).
    """
    from radar_odom.atomic import write_text_atomic

    path = _output_dir(out_dir)
    written = []
    results = path / "results.json"
    write_text_atomic(results, json.dumps(result.to_json(), indent=2, allow_nan=False) + "\n")
    written.append(results)
    trials = path / "trials.json"
    write_text_atomic(trials, json.dumps([_jsonable(r.to_json()) for r in result.rows], allow_nan=False) + "\n")
    written.append(trials)
    table = path / "table.md"
    write_text_atomic(table, format_table(result))
    written.append(table)
    written.extend(plot_result(result, path))
    return written


def load_result(path: str | os.PathLike[str]) -> MonteCarloResult:
    """Read back a run that :func:`write_outputs` stored.

    Parameters
    ----------
    path : path-like
        The ``results.json`` file, or the folder holding it. A ``trials.json`` beside it
        fills :attr:`MonteCarloResult.rows`; without one the rows are empty.

    Returns
    -------
    MonteCarloResult
        As :meth:`MonteCarloResult.from_json`; ``load_result(p).to_json()`` equals the
        file's content.

    Raises
    ------
    DataFormatError
        No such file, not JSON, or not the layout of ``results.json`` / ``trials.json``;
        the message names the file.
    """
    given = Path(path).expanduser()
    file = given / "results.json" if given.is_dir() else given
    if not file.is_file():
        raise DataFormatError(f"{given}: no results.json there (expected the file or the folder holding it)")
    trials = file.with_name("trials.json")

    def read(name: Path) -> Any:
        try:
            return json.loads(name.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DataFormatError(f"{name}: cannot read it as JSON ({exc})") from None

    rows: list[TrialRow] = []
    if trials.is_file():
        try:
            rows = [_row_from_json(r) for r in read(trials)]
        except (KeyError, TypeError, ValueError) as exc:
            detail = f"{type(exc).__name__}: {exc}"
            raise DataFormatError(f"{trials}: not the layout of trials.json ({detail})") from None
    try:
        return MonteCarloResult.from_json(read(file), rows)
    except DataFormatError as exc:
        raise DataFormatError(f"{file}: {str(exc).removeprefix('results: ')}") from None


def _fmt(x: float, digits: int = 4) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}"


def _fmt_g(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.3g}"


def format_table(result: MonteCarloResult) -> str:
    """Markdown table of a run in the layout of the paper's tables.

    Case A (Table II): rows vx, vy, vz in mm/s and wx, wy, wz in rad/s, one column per
    method holding "mean abs error; variance". Sweep cases (Table III, Figs. 6-7): one row
    per point, one column per method and component holding the mean absolute error.
    """
    definition = result.definition
    lines = [
        f"Produced by `{result.command}` (radar_odom {result.settings.get('radar_odom_version', '?')}); "
        f"trials per point: {result.trials}, seed {result.seed}.",
        "",
        f"Case {result.case}: {definition.description}"
        + ("" if result.n_targets_override is None else f", here with {result.n_targets_override} targets per point")
        + ". Errors are estimate - truth over the valid trials.",
        "",
    ]
    if len(definition.points) == 1:
        summary = result.points[0].methods
        lines.append("| component | " + " | ".join(f"{m}: mean abs error; variance" for m in result.methods) + " |")
        lines.append("|---|" + "---|" * len(result.methods))
        for axis in AXES:
            velocity = axis.startswith("v")
            unit = "mm/s; (m/s)^2" if velocity else "rad/s; (rad/s)^2"
            cells = []
            for m in result.methods:
                stats = summary[m].axes[axis]
                mean = stats.mean_abs * 1e3 if velocity else stats.mean_abs
                cells.append(f"{_fmt(mean, 2 if velocity else 4)}; {_fmt_g(stats.var)}")
            lines.append(f"| {axis} [{unit}] | " + " | ".join(cells) + " |")
        lines.append("| valid / invalid trials | " + " | ".join(
            f"{summary[m].n_valid} / {summary[m].n_invalid}" for m in result.methods) + " |")
        lines.append("| NEES mean (consistent: number of estimated components, 6 or 3) | " + " | ".join(
            _fmt(summary[m].nees_mean, 2) for m in result.methods) + " |")
        lines.append("| velocity NEES mean (3 when consistent); share > 11.34 (1 %) | " + " | ".join(
            f"{_fmt(summary[m].nees_velocity_mean, 2)}; {_fmt(summary[m].velocity_nees_above_99, 2)}"
            for m in result.methods) + " |")
        lines.append("| rotation claimed (share of valid); its NEES mean (3) | " + " | ".join(
            f"{_fmt(summary[m].rotation_claimed_fraction, 2)}; {_fmt(summary[m].nees_rotation_mean, 2)}"
            for m in result.methods) + " |")
        lines.append("| median estimation time [s] | " + " | ".join(
            _fmt(summary[m].time_median_s, 3) for m in result.methods) + " |")
        lines.append("")
        for m in result.methods:
            medians = [summary[m].axes[a].median_abs * (1e3 if a.startswith("v") else 1.0) for a in AXES]
            lines.append(
                f"{m} median abs error (less sensitive to outlier trials): "
                + ", ".join(f"{a} {_fmt(x, 2 if a.startswith('v') else 4)}" for a, x in zip(AXES, medians))
                + " (mm/s, rad/s)."
            )
    else:
        header = [definition.sweep_label or "point"]
        for m in result.methods:
            header += [f"{m} {a} [{'m/s' if a.startswith('v') else 'rad/s'}]" for a in AXES]
            header.append(f"{m} valid")
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|---|" + "---:|" * (len(header) - 1))
        for p in result.points:
            cells = [p.label]
            for m in result.methods:
                s = p.methods[m]
                cells += [_fmt(s.axes[a].mean_abs) for a in AXES]
                cells.append(f"{s.n_valid}/{s.n_valid + s.n_invalid}")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        lines.append("Cells: mean absolute error over the valid trials; 'valid': valid / all trials.")
        lines.append("")
        lines.append("Consistency: velocity NEES mean (3 when consistent); share above 11.34 (1 %); share of the "
                     "valid trials that claim the rotation; its NEES mean (3).")
        lines.append("")
        lines.append("| " + (definition.sweep_label or "point") + " | " + " | ".join(result.methods) + " |")
        lines.append("|---|" + "---|" * len(result.methods))
        for p in result.points:
            lines.append(f"| {p.label} | " + " | ".join(
                f"{_fmt(p.methods[m].nees_velocity_mean, 2)}; {_fmt(p.methods[m].velocity_nees_above_99, 2)}; "
                f"{_fmt(p.methods[m].rotation_claimed_fraction, 2)}; {_fmt(p.methods[m].nees_rotation_mean, 2)}"
                for m in result.methods) + " |")
    return "\n".join(lines) + "\n"


# -- figures -------------------------------------------------------------------------------


def plot_result(result: MonteCarloResult, out_dir: str | os.PathLike[str]) -> list[Path]:
    """PNG figures of a run; returns the files written.

    Case A: per-trial velocity errors [mm/s] (as Fig. 4) in ``velocity_errors.png`` and
    rotation-rate errors [rad/s] (Fig. 5) in ``rotation_errors.png``. Sweep cases: mean
    absolute error per component against the sweep value (Figs. 6-7) in
    ``mean_abs_error.png``; points off the sweep (case D extreme) are in the table only.

    Notes
    -----
    Figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg canvas, not
    through pyplot, so the caller's matplotlib backend is left as it is.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from radar_odom.atomic import atomic_path

    out = Path(out_dir)
    written: list[Path] = []

    def save(fig: Figure, name: str) -> None:
        FigureCanvasAgg(fig)
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp, dpi=120, format="png")
        written.append(out / name)

    if len(result.definition.points) == 1:
        point = result.points[0]
        for name, axes, scale, unit, title in (
            ("velocity_errors.png", AXES[:3], 1e3, "mm/s", "velocity"),
            ("rotation_errors.png", AXES[3:], 1.0, "rad/s", "angular velocity"),
        ):
            fig = Figure(figsize=(7, 6.5), layout="constrained")
            subplots = fig.subplots(3, 1, sharex=True)
            for j, (ax, axis) in enumerate(zip(subplots, axes)):
                k = AXES.index(axis)
                for m in result.methods:
                    rows = [r for r in result.rows if r.point_index == point.index and r.method == m]
                    trials = [r.trial for r in rows]
                    errors = [r.error[k] * scale for r in rows]
                    ax.plot(trials, errors, ".-", lw=0.7, ms=4, label=m)
                ax.axhline(0.0, color="0.6", lw=0.6)
                ax.set_ylabel(f"{axis} error [{unit}]")
                ax.grid(alpha=0.3)
                if j == 0:
                    ax.legend(loc="upper right", fontsize="small")
            from matplotlib.ticker import MaxNLocator

            subplots[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
            subplots[-1].set_xlabel("trial")
            fig.suptitle(f"Case {result.case}: {title} error per trial ({result.trials} trials, seed {result.seed})")
            save(fig, name)
        return written

    on_sweep = [p for p in result.points if p.value is not None]
    if not on_sweep:
        return written
    fig = Figure(figsize=(8, 6.5), layout="constrained")
    subplots = fig.subplots(2, 1, sharex=True)
    x = [p.value for p in on_sweep]
    for ax, axes, unit in ((subplots[0], AXES[:3], "m/s"), (subplots[1], AXES[3:], "rad/s")):
        positive = True
        for i, m in enumerate(result.methods):  # colour: component; line style and marker: method
            style = ("-", "--", ":", "-.")[i % 4]
            marker = ("o", "s", "^", "D")[i % 4]
            for c, axis in enumerate(axes):
                y = [p.methods[m].axes[axis].mean_abs for p in on_sweep]
                positive &= all(math.isfinite(v) and v > 0 for v in y)
                ax.plot(x, y, linestyle=style, marker=marker, ms=4, color=f"C{c}", label=f"{m} {axis}")
        if positive:
            ax.set_yscale("log")
        ax.set_ylabel(f"mean abs error [{unit}]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize="small", ncol=max(1, len(result.methods)))
    if result.definition.log_sweep:
        from matplotlib.ticker import NullFormatter

        subplots[-1].set_xscale("log")
        subplots[-1].xaxis.set_minor_formatter(NullFormatter())
    subplots[-1].set_xticks(x, [p.label for p in on_sweep])
    subplots[-1].set_xlabel(result.definition.sweep_label)
    fig.suptitle(f"Case {result.case}: mean absolute error ({result.trials} trials, seed {result.seed})")
    save(fig, "mean_abs_error.png")
    return written

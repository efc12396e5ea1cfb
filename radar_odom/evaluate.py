"""Sequence evaluation: scenes x estimators x fusion back ends -> APE / RTE / evo rows.

The paper's realistic-scene protocol (Section IV-B, Tables IV and V): a virtual side-looking
radar is driven along a recorded drive (:mod:`radar_odom.scenes`), every raw frame is
simulated exactly, each estimator turns it into an ego-motion estimate, each fusion back end
turns a method's estimates into the car's trajectory, and the metrics compare estimates and
trajectories with the ground truth:

* APE of each radar velocity component over the valid frames (Eq. 32) [m/s];
* RTE over 100 and 300 frames of the fused car trajectory (Eq. 33) [m];
* evo's ATE (SE(3)-aligned and unaligned) and RPE over ``rpe_delta_frames`` poses [m].

Jobs
----
Two stages, each a list of independent jobs for an :class:`~radar_odom.executor.Executor`:

1. **Frames**: a scene's frames are cut into chunks of ``chunk_frames``. A chunk job
   simulates each of its frames once and runs every estimator on it. NDT registers
   consecutive frames, so a chunk after the first also simulates the frame before it and
   registers against it (its motion guess starts afresh at each chunk). Chunks are fixed
   by the configuration, never by the number of workers, so the results do not depend on
   where the jobs ran.
2. **Fusion**: one job per (scene, method) runs every fusion back end on that method's
   estimates and computes the metrics.

Every random number comes from ``seed``: the frames' noise and the scatterers' phases
(:class:`~radar_odom.scenes.drive.DriveConfig`), and the IMU of ``gtsam-imu``
(``SeedSequence([seed, crc32(scene label)])``). The same seed gives the same rows, except
``runtime_s``, which is measured.
"""

from __future__ import annotations

import math
import os
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from radar_odom.egomotion.base import ESTIMATORS, EgoMotion, make_estimator
from radar_odom.errors import ConfigError, RadarOdomError
from radar_odom.executor import Executor, LocalExecutor
from radar_odom.fusion.base import FusionConfig, VehicleModel
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.metrics import (
    evo_ape,
    evo_rpe,
    fraction_above,
    pose_nees,
    rotation_claim_fraction,
    rotation_nees,
    rte,
    velocity_ape,
    velocity_nees,
    velocity_nees_values,
)
from radar_odom.scenes.drive import Drive, DriveConfig, ScattererConfig

__all__ = [
    "DEFAULT_METHODS",
    "DEFAULT_FUSION",
    "DEFAULT_FRAMES",
    "RESULT_KEYS",
    "EvaluationConfig",
    "SceneSpec",
    "ChunkJob",
    "ChunkResult",
    "MethodRun",
    "FusionRun",
    "EvaluationResult",
    "scene_label",
    "run_chunk",
    "run_fusion",
    "evaluate",
    "rows_equal",
]

DEFAULT_METHODS = ("yuan", "modified-doa", "kellner", "ndt")
"""Estimators of the paper's Tables IV and V (the proposed one first)."""
DEFAULT_FUSION = ("dead-reckoning", "ekf", "ekf-imu", "gtsam-batch", "gtsam-isam2", "gtsam-imu")
"""Every fusion back end."""
DEFAULT_FRAMES = 400
"""Frames per scene of the default run: RTE over 300 frames has 100 windows (7.4 s of drive)."""
RTE_WINDOWS = (100, 300)
"""Window lengths of the RTE (Eq. 33) [frames], as the paper's tables."""
RESULT_KEYS = (
    "scene",
    "method",
    "fusion",
    "mode",
    "frames",
    "valid_frames",
    "ape_vx_mps",
    "ape_vy_mps",
    "ape_vz_mps",
    "ape_wz_radps",
    "rotation_claimed_fraction",
    "nees_velocity_mean",
    "velocity_nees_above_99",
    "nees_rotation_mean",
    "rte100_m",
    "rte300_m",
    "ate_m",
    "ate_unaligned_m",
    "rpe_m",
    "nees_pose_mean",
    "runtime_s",
    "error",
)
"""Keys of every row of ``results.json``, in order."""


@dataclass(frozen=True)
class EvaluationConfig:
    """What :func:`evaluate` runs."""

    scenes: tuple[str, ...] = ("scene1", "scene2")
    """Built-in scene names or RadarScenes sequence folders."""
    frames: int | None = DEFAULT_FRAMES
    """Frames per scene; None runs every frame from ``start_frame`` to the end."""
    start_frame: int = 0
    """First frame of each scene."""
    methods: tuple[str, ...] = DEFAULT_METHODS
    """Registered estimator names."""
    fusion: tuple[str, ...] = DEFAULT_FUSION
    """Registered fusion back-end names."""
    seed: int = 0
    """Seed of the frames' noise, the scatterers' phases and the IMU."""
    chunk_frames: int = 40
    """Frames per job of the first stage (part of the experiment's definition: it decides
    where NDT's motion guess restarts; it never depends on the number of workers)."""
    imu_rate_hz: float = 200.0
    """Sample rate of the simulated IMU of ``gtsam-imu`` [Hz]."""
    rpe_delta_frames: int = 100
    """Pose pairs of the evo RPE are this many frames apart (1.85 s with Table I)."""
    drive: DriveConfig = field(default_factory=DriveConfig)
    """Virtual radar settings; its ``seed`` and its scatterers' ``seed`` are replaced by ``seed``."""
    imu_errors: Any = None
    """Calibration errors of the simulated IMU (:class:`~radar_odom.fusion.imu.ImuErrors`):
    None gives the default realistic ones (initial biases drawn from the bias prior, scale
    factors, misalignment, a radar-IMU time offset), ``ImuErrors.none()`` an ideal IMU. The
    realised values are stated in the run's settings."""
    fusion_config: FusionConfig = field(default_factory=lambda: FusionConfig(vehicle=VehicleModel()))
    """Motion prior, vehicle model and priors of every back end. Every scene here is a car
    drive with the body at the rear axle, so the default turns the car model on
    (:class:`~radar_odom.fusion.base.VehicleModel`) with the car's stated dynamics."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenes", tuple(str(s) for s in self.scenes))
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "fusion", tuple(self.fusion))
        if not self.scenes:
            raise ConfigError("EvaluationConfig.scenes: expected at least one scene, got none")
        if len(set(scene_label(s) for s in self.scenes)) != len(self.scenes):
            raise ConfigError(f"EvaluationConfig.scenes: expected distinct scenes, got {self.scenes}")
        for name, values in (("methods", self.methods), ("fusion", self.fusion)):
            if not values or len(set(values)) != len(values):
                raise ConfigError(f"EvaluationConfig.{name}: expected distinct names, got {values!r}")
        for name in ("start_frame", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"EvaluationConfig.{name}: expected an integer >= 0, got {value!r}")
        for name in ("chunk_frames", "rpe_delta_frames"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"EvaluationConfig.{name}: expected a positive integer, got {value!r}")
        if self.frames is not None and (
            isinstance(self.frames, bool) or not isinstance(self.frames, int) or self.frames < 2
        ):
            raise ConfigError(
                f"EvaluationConfig.frames: expected an integer >= 2 or None, got {self.frames!r}"
            )
        if not (math.isfinite(self.imu_rate_hz) and self.imu_rate_hz > 0):
            raise ConfigError(
                f"EvaluationConfig.imu_rate_hz: expected a positive rate, got {self.imu_rate_hz!r}"
            )
        if not isinstance(self.fusion_config, FusionConfig):
            raise ConfigError(
                f"EvaluationConfig.fusion_config: expected a FusionConfig, got {type(self.fusion_config).__name__}"
            )
        if not isinstance(self.drive, DriveConfig):
            raise ConfigError(
                f"EvaluationConfig.drive: expected a DriveConfig, got {type(self.drive).__name__}"
            )

    @property
    def drive_config(self) -> DriveConfig:
        """The virtual radar settings with this evaluation's seed."""
        return replace(
            self.drive,
            seed=self.seed,
            scatterers=replace(self.drive.scatterers or ScattererConfig(), seed=self.seed),
        )


def scene_label(scene: str | os.PathLike[str]) -> str:
    """Short name of a scene in tables and file names: a built-in name, or the folder's name."""
    text = str(scene)
    return Path(text).name if (os.sep in text or Path(text).exists()) else text


@dataclass(frozen=True)
class SceneSpec:
    """One scene of an evaluation: where it is and which frames run."""

    scene: str
    """Built-in scene name or sequence folder."""
    label: str
    """Short name used in the rows and file names."""
    start: int
    """First frame."""
    stop: int
    """One past the last frame."""


@dataclass(frozen=True)
class ChunkJob:
    """First-stage job: frames ``[start, stop)`` of one scene through every estimator."""

    scene: str
    """Built-in scene name or sequence folder."""
    drive: DriveConfig
    """Virtual radar settings (with the evaluation's seed)."""
    methods: tuple[str, ...]
    """Estimators to run."""
    start: int
    """First frame."""
    stop: int
    """One past the last frame."""
    warm_up: bool
    """Also simulate frame ``start - 1`` and feed it to the sequential estimators first."""


@dataclass(frozen=True, eq=False)
class ChunkResult:
    """What a chunk job returns."""

    start: int
    """First frame."""
    estimates: dict[str, list[EgoMotion]]
    """Method -> one estimate per frame, in frame order."""
    seconds: dict[str, float]
    """Method -> processing time of the chunk's frames [s] (not of the warm-up frame)."""
    simulate_s: float
    """Time spent simulating the frames [s]."""


_DRIVES: dict[tuple[str, str], Drive] = {}
"""Drives already opened in this process (a worker reuses them across chunks)."""
_MAX_DRIVES = 4
"""Drives kept open per process (each holds its scatterer map, a few MiB)."""


def _drive(scene: str, config: DriveConfig) -> Drive:
    from radar_odom.scenes import open_drive

    key = (scene, repr(config))
    if key not in _DRIVES:
        if len(_DRIVES) >= _MAX_DRIVES:
            _DRIVES.pop(next(iter(_DRIVES)))
        _DRIVES[key] = open_drive(scene, config)
    return _DRIVES[key]


_SEQUENTIAL = ("ndt",)
"""Estimators whose estimate depends on the previous frame."""


def run_chunk(job: ChunkJob) -> ChunkResult:
    """Simulate the chunk's frames and run every estimator on each (see the module notes)."""
    drive = _drive(job.scene, job.drive)
    estimators = {m: make_estimator(m) for m in job.methods}
    estimates: dict[str, list[EgoMotion]] = {m: [] for m in job.methods}
    seconds = dict.fromkeys(job.methods, 0.0)
    simulate_s = 0.0
    if job.warm_up:
        frame = drive.frame(job.start - 1)
        for m in job.methods:
            if m in _SEQUENTIAL:
                estimators[m].process_frame(frame)
    for k in range(job.start, job.stop):
        t0 = time.perf_counter()
        frame = drive.frame(k)
        simulate_s += time.perf_counter() - t0
        for m, estimator in estimators.items():
            t0 = time.perf_counter()
            estimates[m].append(estimator.process_frame(frame))
            seconds[m] += time.perf_counter() - t0
    return ChunkResult(job.start, estimates, seconds, simulate_s)


@dataclass(frozen=True, eq=False)
class FusionJob:
    """Second-stage job: one method's estimates on one scene through every fusion back end."""

    scene: SceneSpec
    """The scene and its frame range."""
    drive: DriveConfig
    """Virtual radar settings (to reopen the drive for its ground truth)."""
    method: str
    """Estimator name."""
    estimates: tuple[EgoMotion, ...]
    """One estimate per frame, in frame order."""
    estimator_s: float
    """The estimator's processing time over all frames [s]."""
    fusion: tuple[str, ...]
    """Back ends to run."""
    imu_rate_hz: float
    """Sample rate of the simulated IMU of ``gtsam-imu`` [Hz]."""
    seed: int
    """Seed of the IMU's noise."""
    rpe_delta_frames: int
    """Pose-pair distance of the evo RPE [frames]."""
    fusion_config: FusionConfig = field(default_factory=FusionConfig)
    """Priors, vehicle model and motion prior of the back ends."""
    imu_errors: Any = None
    """Calibration errors of the simulated IMU (None: the default realistic ones)."""


@dataclass(frozen=True, eq=False)
class FusionRun:
    """One fusion back end's trajectory of one method on one scene, with its metrics."""

    fusion: str
    """Back-end name."""
    mode: str
    """``online`` (each pose as known right after its step) or ``smoothed``."""
    trajectory: Trajectory | None
    """The car's fused trajectory (None when the back end failed)."""
    truth: Trajectory | None
    """The car's true poses at the trajectory's times."""
    row: dict[str, Any]
    """The ``results.json`` row (keys :data:`RESULT_KEYS`)."""


@dataclass(frozen=True, eq=False)
class MethodRun:
    """One method on one scene: its estimates, the truth at their times, and its fusion runs."""

    scene: str
    """Scene label."""
    method: str
    """Estimator name."""
    estimates: tuple[EgoMotion, ...]
    """One estimate per frame."""
    truth_twists: NDArray[np.float64]
    """(N, 6) the radar's true twist at each estimate's time, radar axes [m/s, rad/s]."""
    runs: tuple[FusionRun, ...]
    """One per fusion back end and mode."""
    imu: dict[str, Any] | None = None
    """The simulated IMU's description with its realised calibration errors (``ImuMeasurements.summary()``),
    when a back end used one."""


def _clean(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _imu(drive: Drive, t0: float, t1: float, rate_hz: float, seed: int, label: str, errors: Any = None) -> Any:
    """The scene's simulated body IMU: seeded by the evaluation's seed and the scene label, so
    every method of a scene sees the same IMU; realistic calibration errors unless ``errors``
    says otherwise."""
    from radar_odom.fusion.imu import ImuErrors, simulate_imu

    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(label.encode())]))
    return simulate_imu(drive.car.to_piecewise_twist(), rate_hz, t0, t1, rng, errors=errors or ImuErrors())


def run_fusion(job: FusionJob) -> MethodRun:
    """Fuse one method's estimates with every back end, in every mode it has, and compute
    the rows (see the module notes)."""
    from radar_odom.fusion.api import backend_class, run_backend
    from radar_odom.fusion.base import interval_bounds, make_steps

    drive = _drive(job.scene.scene, job.drive)
    estimates = list(job.estimates)
    times = np.array([e.time_s for e in estimates])
    truth_twists = drive.radar_trajectory.twist_at(times)
    v_ape = velocity_ape(estimates, truth_twists)
    bounds = interval_bounds(times)
    truth = Trajectory(bounds, drive.car.poses(bounds), backend="ground-truth")
    imu = None
    runs = []

    consistency: dict[str, Any] = {}  # the estimator's claimed uncertainty against the truth
    if v_ape.n_valid:
        consistency = dict(
            rotation_claimed_fraction=_clean(rotation_claim_fraction(estimates)),
            nees_velocity_mean=_clean(velocity_nees(estimates, truth_twists)),
            velocity_nees_above_99=_clean(fraction_above(velocity_nees_values(estimates, truth_twists))),
            nees_rotation_mean=_clean(rotation_nees(estimates, truth_twists)),
        )

    def base_row(backend: str, mode: str) -> dict[str, Any]:
        row: dict[str, Any] = dict.fromkeys(RESULT_KEYS)
        row.update(
            scene=job.scene.label,
            method=job.method,
            fusion=backend,
            mode=mode,
            frames=len(estimates),
            valid_frames=v_ape.n_valid,
            ape_vx_mps=_clean(v_ape["vx"]),
            ape_vy_mps=_clean(v_ape["vy"]),
            ape_vz_mps=_clean(v_ape["vz"]),
            ape_wz_radps=_clean(v_ape["wz"]),
            **consistency,
        )
        return row

    try:
        steps = make_steps(estimates, drive.config.mounting.pose, job.fusion_config)
    except RadarOdomError as exc:  # no valid estimate at all
        steps, steps_error = None, f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
    for backend in job.fusion:
        modes = backend_class(backend).modes
        t0 = time.perf_counter()
        try:
            if steps is None:
                raise _StepsFailed(steps_error)
            if backend_class(backend).needs_imu and imu is None:
                imu = _imu(drive, bounds[0], bounds[-1], job.imu_rate_hz, job.seed, job.scene.label, job.imu_errors)
            trajs = run_backend(
                steps,
                backend,
                initial_pose=truth.poses[0],
                imu=imu if backend_class(backend).needs_imu else None,
                config=job.fusion_config,
            )
        except (RadarOdomError, _StepsFailed, RuntimeError, np.linalg.LinAlgError) as exc:
            # One back end failing (no valid estimate; GTSAM's IndeterminateLinearSystem is a
            # RuntimeError) is a result of the run: the row says why, the others go on.
            reason = str(exc) if isinstance(exc, _StepsFailed) else f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
            for mode in modes:
                row = base_row(backend, mode)
                row.update(runtime_s=round(job.estimator_s + time.perf_counter() - t0, 3), error=reason)
                runs.append(FusionRun(backend, mode, None, truth, row))
            continue
        fusion_s = time.perf_counter() - t0
        for mode, traj in trajs.items():
            row = base_row(backend, mode)
            pos, pos_true = traj.positions, truth.positions
            try:
                ate = evo_ape(traj, truth, align=True)
            except RadarOdomError as exc:  # a straight drive: no SE(3) alignment
                ate, row["error"] = None, str(exc)
            row.update(
                rte100_m=_clean(rte(pos, pos_true, RTE_WINDOWS[0])),
                rte300_m=_clean(rte(pos, pos_true, RTE_WINDOWS[1])),
                ate_m=_clean(ate),
                ate_unaligned_m=_clean(evo_ape(traj, truth, align=False)),
                rpe_m=_clean(evo_rpe(traj, truth, delta_frames=job.rpe_delta_frames)),
                nees_pose_mean=_clean(pose_nees(traj, truth.poses)) if traj.covariances is not None else None,
                runtime_s=round(job.estimator_s + fusion_s, 3),
            )
            runs.append(FusionRun(backend, mode, traj, truth, row))
    return MethodRun(
        job.scene.label, job.method, tuple(estimates), truth_twists, tuple(runs), None if imu is None else imu.summary()
    )


class _StepsFailed(Exception):
    """The estimates gave no steps (every frame invalid): every back end's row says why."""


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    """Everything an evaluation produced."""

    config: EvaluationConfig
    """What ran."""
    scenes: tuple[SceneSpec, ...]
    """The scenes and their frame ranges."""
    methods: tuple[MethodRun, ...]
    """One per (scene, method), scenes in order, methods in order."""
    wall_s: float
    """Wall time of the whole evaluation [s]."""
    simulate_s: float
    """Time spent simulating frames, summed over workers [s]."""

    @property
    def rows(self) -> list[dict[str, Any]]:
        """The ``results.json`` rows: scene, then method, then fusion back end."""
        return [run.row for m in self.methods for run in m.runs]

    def method_run(self, scene: str, method: str) -> MethodRun:
        """The run of one method on one scene (by label)."""
        for m in self.methods:
            if m.scene == scene and m.method == method:
                return m
        raise ConfigError(f"no run of method {method!r} on scene {scene!r}")


def _check_names(config: EvaluationConfig) -> None:
    import radar_odom.egomotion  # noqa: F401  (registers the built-in estimators)
    from radar_odom.fusion.api import _load_builtin as load_backends
    from radar_odom.fusion.base import BACKENDS

    load_backends()
    for m in config.methods:
        if m not in ESTIMATORS:
            raise ConfigError(f"unknown estimator {m!r}; registered: {', '.join(sorted(ESTIMATORS))}")
    for b in config.fusion:
        if b not in BACKENDS:
            raise ConfigError(f"unknown fusion back end {b!r}; registered: {', '.join(sorted(BACKENDS))}")


def _scene_spec(scene: str, config: EvaluationConfig) -> SceneSpec:
    drive = _drive(scene, config.drive_config)
    n = len(drive)
    start = config.start_frame
    stop = n if config.frames is None else start + config.frames
    if stop > n or stop - start < 2:
        raise ConfigError(
            f"scene {scene_label(scene)!r} has {n} frames; expected --start-frame {start} with "
            f"--frames {config.frames} to fit (at most {max(n - start, 0)} frames from there)"
        )
    return SceneSpec(scene, scene_label(scene), start, stop)


_NOT_IN_CHUNKS = ("fusion/", "report.py", "metrics.py", "cli.py", "executor.py", "montecarlo.py")
"""Package sources that a chunk's estimates do not depend on (left out of its cache key)."""


def _chunk_key(job: ChunkJob, digest: str) -> str:
    """Cache key of a chunk: its definition and the digest of the package's sources."""
    import hashlib

    return hashlib.sha1(f"{digest}|{job!r}".encode()).hexdigest()[:20]


def _cached_chunks(
    jobs: list[ChunkJob], executor: Executor, progress: bool, cache_dir: str | os.PathLike[str] | None
) -> list[ChunkResult]:
    """Run the chunk jobs, reusing (and storing) their results in ``cache_dir`` when given.

    The entries are data, never code (:mod:`radar_odom.cache`: ``.npz`` arrays and JSON,
    read without pickle); a damaged or foreign entry is logged as a warning and recomputed.
    Logs ``chunk cache DIR: reused N of M chunks ...`` at INFO level
    (``logging.getLogger("radar_odom.evaluate")``).

    Raises
    ------
    ConfigError
        If ``cache_dir`` names an existing file.
    OutputError
        If the folder cannot be created or an entry cannot be written.
    """
    import logging

    from radar_odom.cache import ChunkCache

    if cache_dir is None:
        return executor.map(run_chunk, jobs, progress=progress, desc="frames (chunks)")
    from radar_odom.montecarlo import source_digest

    cache = ChunkCache(cache_dir, source_digest(exclude=_NOT_IN_CHUNKS))
    keys = [_chunk_key(j, cache.digest) for j in jobs]
    results: list[ChunkResult | None] = [
        cache.load(key, job.methods, job.stop - job.start) for key, job in zip(keys, jobs)
    ]
    todo = [i for i, r in enumerate(results) if r is None]
    fresh = executor.map(run_chunk, [jobs[i] for i in todo], progress=progress, desc="frames (chunks)")
    for i, result in zip(todo, fresh):
        cache.store(keys[i], result)
        results[i] = result
    stats = cache.stats
    logging.getLogger(__name__).info(
        "chunk cache %s: reused %d of %d chunks (%d missing, %d unusable, recomputed)",
        cache.folder,
        stats.reused,
        stats.total,
        stats.missing,
        stats.rejected,
    )
    return results  # type: ignore[return-value]


def evaluate(
    config: EvaluationConfig | None = None,
    executor: Executor | None = None,
    progress: bool = False,
    cache_dir: str | os.PathLike[str] | None = None,
) -> EvaluationResult:
    """Run scenes x estimators x fusion back ends and compute every metric.

    Parameters
    ----------
    config : EvaluationConfig, optional
        Scenes, frames, methods, back ends, seed; the defaults reproduce the main job.
    executor : Executor, optional
        Where the jobs run; a :class:`~radar_odom.executor.LocalExecutor` over every core
        when None. The results do not depend on it.
    progress : bool
        Progress bars over the jobs.
    cache_dir : path, optional
        Keep each chunk's estimates here (pickles keyed by the chunk's definition and a digest
        of the sources they depend on: simulation, scenes, estimators; a change there
        invalidates them, a change of fusion or metrics does not) and reuse them on the next
        call: a rerun with other fusion settings,
        or after an interruption, simulates only what is missing. Only for files this
        library wrote (pickle).

    Returns
    -------
    EvaluationResult

    Raises
    ------
    ConfigError
        Unknown scene, estimator or back end, or a frame range that does not fit a scene.
    """
    config = config or EvaluationConfig()
    _check_names(config)
    executor = executor or LocalExecutor()
    t_start = time.perf_counter()
    drive_config = config.drive_config
    specs = tuple(_scene_spec(s, config) for s in config.scenes)
    jobs = [
        ChunkJob(
            spec.scene,
            drive_config,
            config.methods,
            k,
            min(k + config.chunk_frames, spec.stop),
            k > spec.start,
        )
        for spec in specs
        for k in range(spec.start, spec.stop, config.chunk_frames)
    ]
    chunks = _cached_chunks(jobs, executor, progress, cache_dir)
    fusion_jobs = []
    simulate_s = 0.0
    for spec in specs:
        mine = [c for j, c in zip(jobs, chunks) if j.scene == spec.scene]
        simulate_s += sum(c.simulate_s for c in mine)
        for m in config.methods:
            ests = tuple(e for c in mine for e in c.estimates[m])
            fusion_jobs.append(
                FusionJob(
                    spec,
                    drive_config,
                    m,
                    ests,
                    sum(c.seconds[m] for c in mine),
                    config.fusion,
                    config.imu_rate_hz,
                    config.seed,
                    config.rpe_delta_frames,
                    config.fusion_config,
                    config.imu_errors,
                )
            )
    methods = executor.map(run_fusion, fusion_jobs, progress=progress, desc="fusion")
    return EvaluationResult(config, specs, tuple(methods), time.perf_counter() - t_start, simulate_s)


def rows_equal(
    a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]], ignore: tuple[str, ...] = ("runtime_s",)
) -> bool:
    """True when two lists of rows agree on every key but ``ignore`` (the measured times)."""
    strip = [{k: v for k, v in r.items() if k not in ignore} for r in a]
    other = [{k: v for k, v in r.items() if k not in ignore} for r in b]
    return strip == other

"""The proposed estimator: 3-D ego-motion from one raw frame (Yuan et al. 2023, Algorithm 2).

``YuanEstimator.process_frame`` follows the paper's steps; the corrections that decide
mm/s accuracy (docs/method.md sections 4.10-4.17) are named steps with a switch each in
:class:`YuanConfig`, so their effect can be measured. One estimate is the numbered steps of
``YuanEstimator._estimate``, each a named call; the cell measurement it shares with the
baselines is :mod:`radar_odom.egomotion.cells`, its settings :class:`YuanConfig` live in
:mod:`radar_odom.egomotion.yuan_config` (both re-exported here).

A linear array (elements on a line, e.g. TI's AWR1642, 2 TX x 4 RX along y) measures one
direction cosine per cell. With the stated assumption that the targets lie near the plane of
the array axis and the boresight (:func:`~radar_odom.dsp.angles.linear_array_plane`; the
radar's horizontal plane for a horizontal array) each direction is put in that plane, the two
in-plane velocity components are fitted, and the rotation about the plane's normal is
estimated when the frame can claim it (the rules of a planar array). The velocity normal to the
plane and the rotation about the in-plane axes are unobserved: 0 with
:data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE`. The assumption's error, the velocity
error of targets at :attr:`YuanConfig.plane_elevation_max_deg` off the plane, is part of the
covariance; a frame whose cells contradict the assumption (residuals above the cells' noise
model, or most cells rejected) is invalid with the reason (docs/linear_arrays.md).

References
----------
.. [1] S. Yuan, S. Zhu, F. Fioranelli, A. G. Yarovoy, "3-D Ego-Motion Estimation Using
   Multi-Channel FMCW Radar", IEEE Trans. Radar Systems, vol. 1, pp. 368-381, 2023.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from radar_odom.dsp.angles import LinearArrayPlane, linear_array_plane
from radar_odom.egomotion.base import UNOBSERVED_VARIANCE, EgoMotion, build_config, register_estimator
# The shared cell measurement (re-exported: CellConfig, CellExtractionError, DetectedCells and
# measure_cells were defined here before, and user code imports them from this module).
from radar_odom.egomotion.cells import (
    CellConfig,
    CellExtractionError,
    DetectedCells,
    _measure_cells,
    _Stopwatch,
    measure_cells,
)
from radar_odom.egomotion.robust import RobustFit, plain_linear_fit, robust_linear_fit
from radar_odom.egomotion.rotation import direction_rate_system, kabsch, skew
from radar_odom.egomotion.translation import (
    ambiguity_period_mps,
    combined_phase_difference,
    pattern_search_velocity,
    resolve_ambiguity,
)
from radar_odom.egomotion.yuan_config import YuanConfig
from radar_odom.errors import ConfigError, EstimationError
from radar_odom.frame import Frame
from radar_odom.motion import rotation_to_euler
from radar_odom.radar import RadarConfig

__all__ = [
    "YuanConfig",
    "YuanEstimator",
    "CellMeasurements",
    "CellConfig",
    "CellExtractionError",
    "DetectedCells",
    "measure_cells",
]


@dataclass(frozen=True, eq=False)
class CellMeasurements:
    """What the estimator measured in each detected cell (exposed for inspection and plots).

    k cells that passed the Doppler gate; ``u . v`` is the projection of the radar's velocity
    on the cell's direction (minus its radial velocity).
    """

    range_bins: NDArray[np.int64]
    """(k,) detected range bin."""
    doppler_bins: NDArray[np.int64]
    """(k,) detected (unshifted) Doppler bin."""
    ranges_m: NDArray[np.float64]
    """(k,) range at the groups' mean time, from the origin [m]."""
    directions0: NDArray[np.float64]
    """(k, 3) unit direction from the origin at group u0 (Eq. 22-24)."""
    directions1: NDArray[np.float64]
    """(k, 3) unit direction from the origin at group u1 (Eq. 22-24)."""
    coarse_mps: NDArray[np.float64]
    """(k,) u . v from the interpolated Doppler bin [m/s]."""
    fine_mps: NDArray[np.float64]
    """(k,) u . v from the phase difference (Eq. 25), ambiguity resolved [m/s]."""
    velocity_inliers: NDArray[np.bool_]
    """(k,) cells in the final velocity fit."""
    rotation_inliers: NDArray[np.bool_]
    """(k,) cells in the final rotation fit."""


@dataclass(frozen=True, eq=False)
class _GatedCells:
    """Step 3 of :meth:`YuanEstimator._estimate`: the coarse Doppler fit over all measured cells
    and the k cells that passed the per-cell Doppler gate (their per-cell arrays, in gate order)."""

    a_all: NDArray[np.float64]
    """(k_all, p) effective directions of all measured cells, in the fitted components."""
    coarse_fit: RobustFit
    """Fit of the fitted components to the cells' Doppler-bin ``u . v``."""
    coarse_v: NDArray[np.float64]
    """(3,) coarse (Doppler-bin) velocity [m/s]."""
    keep: NDArray[np.intp]
    """(k,) indices of the kept cells among all measured ones."""
    n_measured: int | None
    """A linear array's number of measured cells (None for a planar array)."""
    m: NDArray[np.int64]
    n: NDArray[np.int64]
    ranges: NDArray[np.float64]
    rb0: NDArray[np.float64]
    rb1: NDArray[np.float64]
    dirs0: NDArray[np.float64]
    dirs1: NDArray[np.float64]
    z0: NDArray[np.complexfloating]
    z1: NDArray[np.complexfloating]
    u_eff: NDArray[np.float64]
    arms: NDArray[np.float64]
    phase: NDArray[np.float64]
    fine: NDArray[np.float64]
    """(k,) ``u . v`` from the phase difference, cycles from the coarse velocity [m/s]."""
    coarse: NDArray[np.float64]
    wavelengths: NDArray[np.float64]
    weights: NDArray[np.float64]
    """(k,) relative weights of the cells' phase-difference values (:meth:`YuanEstimator._cell_weights`)."""


@dataclass(frozen=True, eq=False)
class _RotationFit:
    """A rotation fit (:meth:`YuanEstimator._rotation`) and whether the frame claims it."""

    omega: NDArray[np.float64]
    covariance: NDArray[np.float64]
    omega_v: NDArray[np.float64]
    """d omega / d v."""
    inliers: NDArray[np.bool_]
    claimed: bool
    claim_reason: str


@dataclass(frozen=True, eq=False)
class _PhaseMotion:
    """Step 4 of :meth:`YuanEstimator._estimate`: the phase-difference velocity and the rotation."""

    vfit: RobustFit
    fine: NDArray[np.float64]
    """(k,) the cells' fine ``u . v`` with the cycles of the last translation fit [m/s]."""
    velocity: NDArray[np.float64]
    rotation: _RotationFit
    weights: NDArray[np.float64]
    """(k,) the relative weights of the last translation fit (with its direction-rate term)."""
    rate_std: NDArray[np.float64]
    """(k,) each cell's direction-rate standard deviation in the weights' relative units."""


@dataclass(frozen=True, eq=False)
class _FrameVelocity:
    """Step 6 of :meth:`YuanEstimator._estimate`: the velocity the frame reports after the
    frame-level Doppler gate, the phase one or (``source="doppler"``) the Doppler-bin one."""

    source: str
    velocity: NDArray[np.float64]
    sigma: float
    inliers: NDArray[np.bool_]
    fit_cov: NDArray[np.float64]
    """The velocity fit's own covariance (the gate and the window choice use it)."""
    v_cov: NDArray[np.float64]
    v_to_omega: NDArray[np.float64]
    gap: NDArray[np.float64]
    """Phase velocity minus the Doppler one [m/s]."""
    gap_m2: float
    """Its squared Mahalanobis distance under the two fits' covariances."""
    rotation: _RotationFit


@register_estimator("yuan")
class YuanEstimator:
    """3-D ego-motion from the phase differences of two chirp groups of one frame.

    Parameters
    ----------
    config : YuanConfig, optional
        Settings; default :class:`YuanConfig()`.
    **options
        Fields of :class:`YuanConfig`, as an alternative to ``config``.

    Attributes
    ----------
    config : YuanConfig
        The settings in use.
    last_cells : CellMeasurements or None
        Per-cell measurements of the last valid estimate made by :meth:`process_frame`
        (None after an invalid one).

    Raises
    ------
    ConfigError
        If both ``config`` and ``options`` are given or an option is invalid.

    References
    ----------
    .. [1] S. Yuan, S. Zhu, F. Fioranelli, A. G. Yarovoy, "3-D Ego-Motion Estimation Using
       Multi-Channel FMCW Radar", IEEE Trans. Radar Systems, vol. 1, pp. 368-381, 2023,
       Section III, Algorithm 2.
    """

    def __init__(self, config: YuanConfig | None = None, **options: Any) -> None:
        self.config = build_config("YuanEstimator", YuanConfig, config, options)
        self.last_cells: CellMeasurements | None = None

    def process_frame(self, frame: Frame) -> EgoMotion:
        """Estimate (v, omega) over one frame; invalid (not an exception) when it cannot.

        With ``window="auto"`` the frame is estimated with a Hann window and, when that
        estimate's velocity uncertainty exceeds ``auto_window_max_std_mps`` (dense scenes,
        where the wider main lobes merge cells), also without a window; the estimate with
        the smaller velocity fit covariance is returned (``diagnostics["window"]`` says which),
        its covariance widened by the two estimates' disagreement (:func:`_with_disagreement`).

        Parameters
        ----------
        frame : Frame
            Raw cube (n_virtual, n_chirps, n_samples) with its radar and array.

        Returns
        -------
        EgoMotion
            ``velocity_mps`` (vx, vy, vz) [m/s] and ``angular_velocity_radps`` (pitch, roll,
            yaw rate) [rad/s] in the radar frame, at the midpoint between the two groups'
            centres, with a (6, 6) covariance; ``diagnostics`` holds the inlier counts, the
            groups (u0, u1), the window and the time per stage. Invalid when too few cells
            are usable.

        Raises
        ------
        ConfigError
            If the chirp groups of the configuration do not fit in the frame's chirps.

        Notes
        -----
        Steps (docs/method.md section 4): chirp groups at u0 and u1; range-Doppler spectra
        (Eq. 13); CA-CFAR on the reference channel at u0, one synthetic target per cell
        (Eq. 15); angles per cell in both groups (Eq. 22-24); a coarse velocity from the
        Doppler bins that fixes the integer cycles; phase differences ``P = Z(u1) / Z(u0)``
        (Eq. 25) fitted to the model of Eq. 26 by least squares (or pattern search) for
        (vx, vy, vz) (Eq. 27); rotation by Kabsch on the Eq. 28 points with Eq. 29-30, or by
        the robust direction-rate fit (``rotation="direction-rates"``). Translation and
        rotation are each corrected with the other twice; only a rotation the frame claims
        (enough inliers, a plausible rate, a bounded rate uncertainty) corrects the velocity,
        and an unclaimed one is reported as 0 with
        :data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE` (``diagnostics["rotation_claimed"]``,
        ``diagnostics["rotation_claim"]`` says why). The velocity covariance adds to the
        weighted fit's the errors common to all cells and the rotation's uncertainty.
        """
        cfg = self.config
        if cfg.window != "auto":
            return self._estimate(frame, cfg)
        first = self._estimate(frame, replace(cfg, window="hann"))
        if first.valid and _velocity_spread(first) <= cfg.auto_window_max_std_mps:
            return first
        second = self._estimate(frame, replace(cfg, window="none"))
        if not second.valid:
            return first
        if not first.valid:
            return second
        # An estimate whose phase velocity agreed with its Doppler one beats one that fell back
        # to the Doppler bins (its own data disagreed with itself); then the smaller spread.
        def rank(result: EgoMotion) -> tuple[bool, float]:
            return result.diagnostics.get("velocity_source") == "doppler", _velocity_spread(result)

        chosen, other = (second, first) if rank(second) < rank(first) else (first, second)
        return _with_disagreement(chosen, other)

    def _estimate(self, frame: Frame, cfg: YuanConfig) -> EgoMotion:
        """One estimate with a fixed window (``cfg.window`` is ``hann`` or ``none``)."""
        # 1. Chirp groups (u0, u1), the estimate's time, and a linear array's plane: a linear
        # array observes the velocity in the plane of its axis and the boresight and the
        # rotation about that plane's normal, so the fits run in those components (basis_v,
        # normal; None for a planar array, whose fits are the full 3-D ones).
        radar = frame.radar
        u0, u1 = cfg.groups(radar.n_chirps)
        sep = u1 - u0
        dt = radar.pri_s * sep
        t_mid = frame.start_time_s + radar.pri_s * (u0 + u1 + cfg.group_length - 1) / 2
        self.last_cells = None
        plane = linear_array_plane(frame.array) if frame.array.aperture_rank == 1 else None
        if plane is not None and (cfg.solver == "pattern-search" or cfg.rotation == "kabsch"):
            raise ConfigError(
                "YuanEstimator: a linear array is estimated with solver='fast' and rotation='direction-rates'; got "
                f"solver={cfg.solver!r}, rotation={cfg.rotation!r}"
            )
        basis_v = None if plane is None else plane.basis
        normal = None if plane is None else plane.normal

        # 2. Cells (cells._measure_cells): dead channels left out, range-Doppler spectra of
        # both groups (Eq. 13), CFAR at u0 (one synthetic target per cell), sub-bin range and
        # Doppler, angles at u0 and u1 (Eq. 22-24), geometry referred to the origin.
        clock = _Stopwatch()
        try:
            cells = _measure_cells(frame, cfg.cells, (u0, u1), cfg.group_length, clock, allow_linear=True)
        except CellExtractionError as exc:
            return EgoMotion.invalid(t_mid, exc.n_detections, str(exc), self.name)
        rng = np.random.default_rng(cfg.seed)
        n_cells = len(cells)  # the cells an invalid result reports: all of them until the gate keeps some

        try:
            # 3. Coarse velocity from the Doppler bins, the phase differences' ambiguity
            # resolved with it, and the per-cell Doppler gate.
            gated = self._gate_cells(cells, cfg, radar, sep, rng, basis_v, plane is not None)
            n_cells = int(gated.m.size)
            # 4. Translation and rotation, alternated: each corrected with the other.
            motion = self._alternate_passes(gated, cfg, radar, sep, dt, rng, basis_v, normal, clock)
            # 5. Velocity covariance: the weighted fit's (never below its per-cell model), plus
            # the error common to all cells, plus the rotation term's uncertainty.
            v_cov, v_to_omega = self._velocity_covariance(
                motion.vfit, _observed(gated.u_eff, basis_v), gated.arms, motion.weights,
                motion.rate_std,
            )
            # 6. The frame-level Doppler gate: the phase velocity must agree with the Doppler one.
            result = self._frame_doppler_gate(gated, motion, v_cov, v_to_omega, cfg, dt, rng, basis_v, normal)
            # 7. A linear array's plane assumption, tested on the frame's own data: the phase
            # fit's residuals against the cells' noise model, and the share of cells it keeps.
            plane_check = None
            if plane is not None:
                plane_check = self._plane_check(motion.vfit, gated.a_all[gated.keep], motion.weights, len(cells))
                if plane_check.reason is not None:
                    raise EstimationError(plane_check.reason)
        except EstimationError as exc:
            return EgoMotion.invalid(t_mid, n_cells, str(exc), self.name)

        # 8. Joint covariance of (v, omega).
        omega, cov, fit_cov = self._joint_covariance(gated, motion, result, cfg, plane)

        # 9. The result, with the cells' measurements kept for inspection.
        rotation = result.rotation
        self.last_cells = CellMeasurements(
            gated.m, gated.n, gated.ranges, gated.dirs0, gated.dirs1, gated.coarse, motion.fine,
            result.inliers, rotation.inliers,
        )
        diagnostics = {
            "aperture": "planar" if plane is None else "linear",
            "velocity_inliers": int(np.count_nonzero(result.inliers)),
            "rotation_inliers": int(np.count_nonzero(rotation.inliers)),
            "velocity_sigma_mps": result.sigma,
            "velocity_source": result.source,
            "rotation_observed": rotation.claimed,
            "rotation_claimed": rotation.claimed,
            "rotation_claim": rotation.claim_reason,
            "doppler_disagreement": result.gap_m2,
            "doppler_gap_mps": float(np.linalg.norm(result.gap)),
            "fit_velocity_covariance": fit_cov,
            "groups": (u0, u1),
            "stage_seconds": clock.seconds,
            "window": cfg.window,
        }
        if plane_check is not None:
            diagnostics["plane_check"] = plane_check
        return EgoMotion(t_mid, result.velocity, omega, cov, n_cells, True, self.name, diagnostics)

    # -- stages of _estimate ------------------------------------------------------------

    def _gate_cells(
        self, cells: DetectedCells, cfg: YuanConfig, radar: RadarConfig, sep: int,
        rng: np.random.Generator, basis_v: NDArray[np.float64] | None, linear: bool,
    ) -> "_GatedCells":
        """Step 3: the coarse Doppler fit, the phase differences' cycles, the per-cell Doppler gate.

        Raises :class:`EstimationError` when the coarse fit fails or too few cells pass the gate.
        """
        z0, z1 = cells.values[0], cells.values[-1]
        coarse, wavelengths = cells.coarse_mps, cells.wavelengths_m
        u_eff = cells.effective_directions
        # 3a. Coarse velocity from the Doppler bins: fixes the integer cycles.
        a_all = _observed(u_eff, basis_v)
        # Its inlier threshold: coarse_threshold_mps, at most coarse_threshold_bins of the
        # detection group's Doppler bin (a long group's finer bins give finer values, and
        # a loose threshold lets a wrong velocity along a weakly observed direction win).
        bin_mps = radar.velocity_resolution_mps(cells.detection_length)
        coarse_threshold = min(cfg.coarse_threshold_mps, cfg.coarse_threshold_bins * bin_mps)
        coarse_fit = self._fit(a_all[:, None, :], coarse[:, None], rng, a_all.shape[1], 1.0, coarse_threshold)
        coarse_v = _lift(coarse_fit.x, basis_v)
        # 3b. Phase differences (Eq. 25), ambiguity resolved, fine values u . v (Eq. 26).
        phase = combined_phase_difference(z0, z1)
        reference = u_eff @ coarse_v if cfg.ambiguity == "fit" else coarse
        fine = resolve_ambiguity(phase, reference, radar, sep, wavelengths)
        # 3c. A cell's own Doppler must agree with its fine value: otherwise it is a moving
        # target whose velocity happens to alias onto the static pattern (or a bad cell).
        # Never tighter than the sub-bin bias every Doppler value carries (doppler_bias_mps).
        doppler_gate = min(cfg.doppler_gate_mps, max(cfg.doppler_gate_bins * bin_mps, cfg.doppler_bias_mps))
        own = np.abs(fine - coarse) <= doppler_gate
        # A linear array's cell off its plane by more than half an ambiguity period gets the
        # wrong cycles from the in-plane coarse velocity and fails this gate: most cells
        # failing it is the plane assumption failing (docs/linear_arrays.md).
        n_measured = len(cells) if linear else None
        if n_measured is not None and (why := _off_plane_share(
            int(np.count_nonzero(own)), n_measured, "agree with their own Doppler", cfg
        )):
            raise EstimationError(why)
        if np.count_nonzero(own) < cfg.min_detections:
            raise EstimationError(f"{np.count_nonzero(own)} cells agree with their own Doppler")
        keep = np.flatnonzero(own)
        wavelengths, z0 = wavelengths[keep], z0[keep]
        return _GatedCells(
            a_all=a_all,
            coarse_fit=coarse_fit,
            coarse_v=coarse_v,
            keep=keep,
            n_measured=n_measured,
            m=cells.range_bins[keep],
            n=cells.doppler_bins[keep],
            ranges=cells.ranges_m[keep],
            rb0=cells.group_ranges_m[0][keep],
            rb1=cells.group_ranges_m[-1][keep],
            dirs0=cells.group_directions[0][keep],
            dirs1=cells.group_directions[-1][keep],
            z0=z0,
            z1=z1[keep],
            u_eff=u_eff[keep],
            arms=cells.rotation_arms_m[keep],
            phase=phase[keep],
            fine=fine[keep],
            coarse=coarse[keep],
            wavelengths=wavelengths,
            weights=self._cell_weights(
                cells.snr_db[keep], z0.shape[1], radar, sep, wavelengths,
                None if cells.leakage_mps is None else cells.leakage_mps[keep],  # set with leakage_weighting
            ),
        )

    def _alternate_passes(
        self, g: "_GatedCells", cfg: YuanConfig, radar: RadarConfig, sep: int, dt: float,
        rng: np.random.Generator, basis_v: NDArray[np.float64] | None, normal: NDArray[np.float64] | None,
        clock: _Stopwatch,
    ) -> "_PhaseMotion":
        """Step 4: the phase-difference velocity and the rotation, each corrected with the other.

        Two passes of translation (4a) then rotation (4b); only a rotation the frame claims
        (checked, see :meth:`_claims_rotation`) corrects the velocity by b . omega (about
        u . (omega x p_c) / 2); an unclaimed one corrects nothing, and a correction that is no
        longer claimed after the last pass is undone by a last translation fit (4c).
        """
        phase, fine, u_eff, arms, wavelengths, weights = g.phase, g.fine, g.u_eff, g.arms, g.wavelengths, g.weights
        z0, z1, coarse_fit = g.z0, g.z1, g.coarse_fit
        omega_corr = np.zeros(3)
        for n_pass in range(2):
            # 4a. Translation (Eq. 26-27), the rotation term of omega_corr removed.
            vfit, fine, fit_weights, rate_std = self._phase_velocity(phase, fine, u_eff, arms, omega_corr, radar, sep,
                                                           wavelengths, weights, rng, basis_v, g.n_measured,
                                                           g.ranges)
            velocity = _lift(vfit.x, basis_v)
            clock.lap("translation")
            if cfg.solver == "pattern-search":
                ratios = z1 / z0
                ratios /= np.abs(ratios) + 1e-30
                velocity, _ = pattern_search_velocity(
                    ratios, u_eff, radar, sep, coarse_fit.x, arms @ omega_corr,
                    wavelengths,
                )
                clock.lap("translation")
            # 4b. Rotation, and whether the frame claims it.
            omega, omega_cov, omega_v, rot_inliers = self._rotation(
                g.dirs0, g.dirs1, g.rb0, g.rb1, velocity, omega_corr, dt, rng, vfit.inliers, normal,
            )
            clock.lap("rotation")
            ov = _observed(omega_v, basis_v)
            claimed, claim_reason = self._claims_rotation(
                omega, omega_cov + ov @ vfit.covariance @ ov.T, rot_inliers, normal is not None
            )
            applied = omega_corr
            omega_corr = omega if claimed else np.zeros(3)
        # 4c. The correction used is no longer claimed: the translation without it.
        if not claimed and np.any(applied != 0):
            vfit, fine, fit_weights, rate_std = self._phase_velocity(phase, fine, u_eff, arms, np.zeros(3), radar, sep,
                                                           wavelengths, weights, rng, basis_v, g.n_measured,
                                                           g.ranges)
            velocity = _lift(vfit.x, basis_v)
            if cfg.solver == "pattern-search":
                velocity, _ = pattern_search_velocity(ratios, u_eff, radar, sep, coarse_fit.x, None, wavelengths)
        return _PhaseMotion(
            vfit=vfit, fine=fine, velocity=velocity, weights=fit_weights, rate_std=rate_std,
            rotation=_RotationFit(omega, omega_cov, omega_v, rot_inliers, claimed, claim_reason),
        )

    def _frame_doppler_gate(
        self, g: "_GatedCells", motion: "_PhaseMotion", v_cov: NDArray[np.float64],
        v_to_omega: NDArray[np.float64], cfg: YuanConfig, dt: float, rng: np.random.Generator,
        basis_v: NDArray[np.float64] | None, normal: NDArray[np.float64] | None,
    ) -> "_FrameVelocity":
        """Step 6: the phase-difference velocity must agree with the Doppler bins' (a frame-level gate).

        In dense scenes a handful of cells can agree on a wrong velocity and claim millimetres
        per second. Then the frame's velocity is the Doppler one (and its covariance), and the
        rotation is fitted again with it. Raises :class:`EstimationError` when too few cells
        back the Doppler velocity.
        """
        vfit, coarse_fit, velocity = motion.vfit, g.coarse_fit, motion.velocity
        gap = velocity - g.coarse_v
        gap_obs = gap if basis_v is None else gap @ basis_v  # in the fitted components
        fit_cov = vfit.covariance  # the fit's own (the gate and the window choice use it)
        gap_m2 = float(gap_obs @ np.linalg.solve(coarse_fit.covariance + fit_cov, gap_obs))
        if not (
            cfg.max_doppler_disagreement is not None
            and gap_m2 > cfg.max_doppler_disagreement
            and float(np.linalg.norm(gap)) > cfg.doppler_disagreement_floor_mps
        ):
            return _FrameVelocity(
                "phase", velocity, vfit.sigma, vfit.inliers, fit_cov, v_cov, v_to_omega, gap, gap_m2,
                motion.rotation,
            )
        a_all = g.a_all
        v_cov = self._doppler_covariance(coarse_fit, a_all)
        v_inliers = coarse_fit.inliers[g.keep]
        if np.count_nonzero(v_inliers) < cfg.min_inliers:
            raise EstimationError(
                f"the phase velocity disagrees with the Doppler bins (squared distance {gap_m2:.0f}) "
                f"and only {np.count_nonzero(v_inliers)} cells back the Doppler one"
            )
        velocity = g.coarse_v
        omega, omega_cov, omega_v, rot_inliers = self._rotation(
            g.dirs0, g.dirs1, g.rb0, g.rb1, velocity, np.zeros(3), dt, rng, v_inliers, normal,
        )
        ov = _observed(omega_v, basis_v)
        claimed, claim_reason = self._claims_rotation(
            omega, omega_cov + ov @ v_cov @ ov.T, rot_inliers, normal is not None
        )
        return _FrameVelocity(
            "doppler", velocity, coarse_fit.sigma, v_inliers, coarse_fit.covariance, v_cov,
            np.zeros((a_all.shape[1], 3)), gap, gap_m2,
            _RotationFit(omega, omega_cov, omega_v, rot_inliers, claimed, claim_reason),
        )

    def _joint_covariance(
        self, g: "_GatedCells", motion: "_PhaseMotion", result: "_FrameVelocity", cfg: YuanConfig,
        plane: LinearArrayPlane | None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Step 8: the reported angular velocity, the (6, 6) covariance and the fit's own velocity covariance.

        The velocity error dv and the rotation error dw are coupled: dv = dv_fit + J dw (the
        rotation term removed from every cell, J = v_to_omega) and dw = dw_fit + S dv (the
        direction rates depend on v, S = omega_v), so [[I, -J], [-S, I]] [dv; dw] =
        [dv_fit; dw_fit] with independent right-hand sides. A frame that claims no rotation
        reports 0 and UNOBSERVED_VARIANCE, and its velocity carries the uncorrected rotation
        term of a rate of rate_prior_std_radps.
        """
        rot = result.rotation
        omega, omega_cov, omega_v, claimed = rot.omega, rot.covariance, rot.omega_v, rot.claimed
        v_cov, v_to_omega, fit_cov = result.v_cov, result.v_to_omega, result.fit_cov
        cov = np.zeros((6, 6))
        if plane is not None:
            # The plane assumption's error, for the fit whose velocity the frame reports.
            fitted, rows, w = (
                (motion.vfit, g.a_all[g.keep], motion.weights) if result.source == "phase" else (g.coarse_fit, g.a_all, None)
            )
            v_cov = v_cov + self._plane_assumption_covariance(fitted, rows, w, result.velocity, plane)
            omega, cov = _linear_covariance(
                claimed, omega, v_cov, v_to_omega, omega_v, omega_cov, plane, cfg.rate_prior_std_radps
            )
            fit_cov = plane.basis @ fit_cov @ plane.basis.T  # the fit's own, zero off the plane
        elif claimed:
            k_mat = np.block([[np.eye(3), -v_to_omega], [-omega_v, np.eye(3)]])
            k_inv = np.linalg.inv(k_mat)
            cov = k_inv @ np.block([[v_cov, np.zeros((3, 3))], [np.zeros((3, 3)), omega_cov]]) @ k_inv.T
            cov = (cov + cov.T) / 2
        else:
            omega = np.zeros(3)
            cov[:3, :3] = v_cov + cfg.rate_prior_std_radps**2 * v_to_omega @ v_to_omega.T
            cov[3:, 3:] = UNOBSERVED_VARIANCE * np.eye(3)
        return omega, cov, fit_cov

    def iter_updates(self, frame: Frame, stride: int, separation: int) -> Iterator[EgoMotion]:
        """Chirp-rate updates: estimates from sliding pairs of groups within a frame (Fig. 2).

        Pairs (u, u + separation) for u = 0, stride, 2 stride, ... while the second group
        fits; each estimate refers to its own midpoint time.

        Parameters
        ----------
        frame : Frame
            Raw cube with its radar and array.
        stride : int
            Chirps between the first groups of consecutive pairs (>= 1); the update period
            is ``stride * pri_s`` [s].
        separation : int
            u1 - u0 in chirps (>= 1).

        Yields
        ------
        EgoMotion
            One estimate per pair, as :meth:`process_frame` with ``first_group = u`` and
            this ``separation``.

        Raises
        ------
        ConfigError
            If ``stride`` or ``separation`` is not positive, or two groups ``separation``
            apart do not fit in the frame (raised on the first iteration).
        """
        if stride < 1 or separation < 1:
            raise ConfigError(f"iter_updates: stride and separation must be positive, got {stride}, {separation}")
        last = frame.radar.n_chirps - self.config.group_length - separation
        if last < 0:
            raise ConfigError(
                f"iter_updates: groups of {self.config.group_length} chirps {separation} apart do not fit in "
                f"{frame.radar.n_chirps} chirps"
            )
        for u0 in range(0, last + 1, stride):
            yield YuanEstimator(replace(self.config, first_group=u0, separation=separation)).process_frame(frame)

    # -- steps --------------------------------------------------------------------------

    def _fit(
        self,
        a: NDArray[np.float64],
        y: NDArray[np.float64],
        rng: np.random.Generator,
        min_cells: int,
        dof: float,
        threshold: float | None,
        hypotheses: int = 200,
        weights: NDArray[np.float64] | None = None,
    ) -> RobustFit:
        if a.shape[0] <= min_cells:
            raise EstimationError(f"{a.shape[0]} cells cannot determine the fit")
        if self.config.robust:
            return robust_linear_fit(
                a, y, rng, min_cells=min_cells, dof_per_cell=dof, threshold=threshold, n_hypotheses=hypotheses,
                weights=weights,
            )
        return plain_linear_fit(a, y, dof_per_cell=dof, weights=weights)

    def _cell_weights(
        self, snr_db: NDArray[np.float64], n_channels: int, radar: RadarConfig, sep: int,
        wavelengths: NDArray[np.float64], leakage_mps: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Relative weight of each cell's phase-difference ``u . v``, in (0, 1], (k,).

        Thermal part: the combined phase of Eq. (M35) over n channels at a per-channel SNR
        (equal for all channels) has variance ``1 / (n SNR)`` [rad^2], times (period / 2 pi)^2 in
        (m/s)^2 (Eq. 26); plus the per-cell model error ``cell_floor_mps``; plus, with
        ``leakage_mps``, the variance of the leakage the cell receives from the other
        detections (Eq. (M76)). The weight is ``floor^2 / variance`` (the fit's residuals set
        the overall scale; the linear arrays' plane test reads ``floor^2 / w_k`` as each cell's
        variance, so the weights are not rescaled).
        """
        period = ambiguity_period_mps(radar, sep, wavelengths)
        snr = 10 ** (np.asarray(snr_db, dtype=np.float64) / 10)
        thermal = (period / (2 * np.pi)) ** 2 / (n_channels * np.maximum(snr, 1.0))
        leakage2 = 0.0 if leakage_mps is None else np.asarray(leakage_mps, dtype=np.float64) ** 2
        return self.config.cell_floor_mps**2 / (thermal + self.config.cell_floor_mps**2 + leakage2)

    def _phase_velocity(
        self, phase: NDArray[np.float64], fine: NDArray[np.float64],
        u_eff: NDArray[np.float64], arms: NDArray[np.float64], omega: NDArray[np.float64],
        radar: RadarConfig, sep: int, wavelengths: NDArray[np.float64], weights: NDArray[np.float64],
        rng: np.random.Generator, basis: NDArray[np.float64] | None = None, n_measured: int | None = None,
        ranges: NDArray[np.float64] | None = None,
    ) -> tuple[RobustFit, NDArray[np.float64], NDArray[np.float64]]:
        """Weighted robust fit of v to the cells' ``u . v`` with the rotation term of ``omega``
        removed (Eq. 26-27), the cycles re-resolved with a first fit; (fit, fine values). With
        ``basis`` (3, m) the fit is of the m components ``v = basis x`` (a linear array's plane);
        with ``n_measured`` (a linear array's cells with valid angles) the fit must keep at least
        ``plane_min_inlier_fraction`` of them (see :meth:`_plane_check`). With ``ranges`` and
        ``rate_weighting`` the weights grow a direction-rate term estimated from the fit's
        residuals and, when the growth is significant, the fit is repeated with them
        (docs/method.md, Eq. (M72)); the weights used and each cell's rate standard deviation
        (zeros without a growth) are returned with the fit and the fine values."""
        cfg = self.config
        offset = arms @ omega  # b . omega
        rate_std = np.zeros_like(weights)
        a = _observed(u_eff, basis)
        p = a.shape[1]
        vfit = self._fit(a[:, None, :], (fine - offset)[:, None], rng, p, 1.0, cfg.fine_threshold_mps, 64, weights)
        if cfg.ambiguity == "fit":  # re-resolve the cycles with the fine fit
            fine = resolve_ambiguity(phase, a @ vfit.x + offset, radar, sep, wavelengths)
            vfit = self._fit(
                a[:, None, :], (fine - offset)[:, None], rng, p, 1.0, cfg.fine_threshold_mps, 64, weights
            )
        if cfg.rate_weighting and ranges is not None and basis is None and cfg.solver == "fast":  # 4.14
            rates2 = _direction_rates_squared(u_eff, ranges, _lift(vfit.x, basis))
            weights, rate_std = rate_weights(weights, rates2, vfit, a)
            if np.any(rate_std > 0):  # refit only with new weights (a refit draws new RANSAC sets)
                vfit = self._fit(
                    a[:, None, :], (fine - offset)[:, None], rng, p, 1.0, cfg.fine_threshold_mps, 64, weights
                )
        if n_measured is not None and (why := _off_plane_share(
            int(np.count_nonzero(vfit.inliers)), n_measured, "agree on the velocity", cfg
        )):
            raise EstimationError(why)
        if np.count_nonzero(vfit.inliers) < cfg.min_inliers:
            raise EstimationError(
                f"only {np.count_nonzero(vfit.inliers)} cells agree on the velocity, fewer than {cfg.min_inliers}"
            )
        return vfit, fine, weights, rate_std

    def _velocity_covariance(
        self, vfit: RobustFit, u_eff: NDArray[np.float64], arms: NDArray[np.float64],
        weights: NDArray[np.float64], rate_std: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Velocity covariance of the weighted phase fit and ``J = dv / d omega`` of its rotation term.

        ``sigma^2 (A^T W A)^-1`` with W the cells' relative weights (:meth:`_cell_weights`) and
        sigma^2 the inliers' weighted residual variance from ``n - 3`` degrees of freedom,
        scaled by :func:`_scale_factor` (``covariance_scale_quantile``: the t-distribution's
        ``nu / (nu - 2)`` by default, or an upper confidence bound), plus ``common_error^2 G 1 1^T G^T``
        (G = (A^T W A)^-1 A^T W over the inliers), plus, with ``rate_error_shared``, the cells'
        direction-rate errors ``d_k = sigma rate_std_k`` as one shared error ``f(nu) G d d^T G^T``
        (docs/method.md, Eq. (M73)). The rotation term removed from cell k is
        ``b_k . omega`` (about ``omega . (p_c x u_k) / 2``), so ``J = -G B`` with rows ``B_k = b_k``.
        """
        inl = vfit.inliers
        a, w = u_eff[inl], weights[inl]
        info_inv = np.linalg.inv(vfit.normal_matrix)
        gain = info_inv @ (a * w[:, None]).T  # (p, n) G
        dof = max(a.shape[0] - a.shape[1], 1)
        cov = vfit.covariance * _scale_factor(dof, self.config.covariance_scale_quantile)
        common = gain @ np.ones(a.shape[0])
        cov = cov + self.config.common_error_mps**2 * np.outer(common, common)
        if rate_std is not None and self.config.rate_error_shared:
            shared = gain @ (vfit.sigma * rate_std[inl])
            cov = cov + _scale_factor(dof, self.config.covariance_scale_quantile) * np.outer(shared, shared)
        return cov, -gain @ arms[inl]

    def _doppler_covariance(self, fit: RobustFit, u_eff: NDArray[np.float64]) -> NDArray[np.float64]:
        """Covariance of the Doppler-bin velocity: the fit's, scaled as in
        :meth:`_velocity_covariance`, plus ``doppler_bias^2 n (A^T A)^-1`` over the n
        inliers: the sub-bin bias depends on where each peak falls in its bin, the same for
        every cell of similar Doppler, so it does not average out over cells (it is counted
        as if the n cells were one)."""
        a = u_eff[fit.inliers]
        dof = max(a.shape[0] - a.shape[1], 1)
        correlated = self.config.doppler_bias_mps**2 * a.shape[0] * np.linalg.inv(fit.normal_matrix)
        return fit.covariance * _scale_factor(dof, self.config.covariance_scale_quantile) + correlated

    def _plane_assumption_covariance(
        self, fit: RobustFit, a: NDArray[np.float64], weights: NDArray[np.float64] | None,
        velocity: NDArray[np.float64], plane: LinearArrayPlane,
    ) -> NDArray[np.float64]:
        """(2, 2) in-plane velocity covariance of a linear array's plane assumption.

        A cell with in-plane direction ``(u_b, u_a)`` (boresight, axis) whose target is at
        elevation ``eps`` off the plane has the boresight component ``sqrt(u_b^2 - sin^2 eps)``:
        its ``u . v`` is smaller by ``d_k = (u_b - sqrt(u_b^2 - sin^2 eps)) v_b`` (about
        ``v_b (1 - cos eps)``), the same sign in every cell. With ``eps`` the stated
        :attr:`YuanConfig.plane_elevation_max_deg` the error is taken as common to all cells:
        ``G d d^T G^T``, G the fit's gain over its inliers (``a`` are the cells' fitted rows).
        """
        s2 = np.sin(np.deg2rad(self.config.plane_elevation_max_deg)) ** 2
        rows = a[fit.inliers]
        w = np.ones(rows.shape[0]) if weights is None else weights[fit.inliers]
        u_b = np.clip(rows[:, 0], 0.0, 1.0)
        d = (u_b - np.sqrt(np.maximum(u_b**2 - s2, 0.0))) * abs(float(velocity @ plane.boresight))
        gain = np.linalg.inv(fit.normal_matrix) @ (rows * w[:, None]).T
        g = gain @ d
        return np.outer(g, g)

    def _plane_check(
        self, fit: RobustFit, a: NDArray[np.float64], weights: NDArray[np.float64], n_cells: int
    ) -> "PlaneCheck":
        """Whether a linear array's frame is consistent with its plane assumption.

        Parameters
        ----------
        fit : RobustFit
            The phase-difference fit of the in-plane velocity ``(v_b, v_a)``.
        a : (k, 2) array
            The k gated cells' fitted rows ``(u_b, u_a)`` (effective directions in the plane).
        weights : (k,) array
            The cells' relative weights (:meth:`_cell_weights`).
        n_cells : int
            Cells measured (valid angles), before the Doppler gate.

        Returns
        -------
        PlaneCheck
            The test statistic and its bound, the cells kept of those measured, and the reason
            the frame is invalid (None when it passes).

        Notes
        -----
        A cell at elevation ``e`` off the plane, with in-plane direction ``(u_b, u_a)``, has the
        true boresight component ``sqrt(u_b^2 - sin^2 e)`` and a component ``sin e`` along the
        normal, so its ``u . v`` differs from the in-plane model by

            delta_k = -(u_b - sqrt(u_b^2 - sin^2 e)) v_b + sin(e) v_n ~ -(1 - cos e) u_b v_b + sin(e) v_n

        (v_n the unobserved velocity along the normal). The part of ``delta`` common to all
        cells biases the velocity and leaves no trace in the residuals; the part that differs
        between cells at different elevations does, and that is what is tested. Each inlier's
        residual ``r_k`` has the variance of the weights' noise model, ``cell_floor^2 / w_k``
        (thermal phase noise from the SNR plus the per-cell floor), plus the spread that the
        stated assumption allows, at most ``d_k^2 / 4`` for a ``delta_k`` confined to an
        interval of length ``d_k = (u_b - sqrt(u_b^2 - sin^2 eps_max)) |v_b|`` (Popoviciu's
        bound). With ``n`` inliers and 2 fitted components,

            T = sum_k r_k^2 / (cell_floor^2 / w_k + d_k^2 / 4)   ~ chi^2(n - 2)

        when the assumption holds; ``T > chi2.isf(plane_false_alarm, n - 2)`` makes the frame
        invalid. Inflating the covariance by ``T / (n - 2)`` instead would not make it honest:
        the fit's covariance already scales with the residuals' own scatter, and off-plane
        targets at elevations spread over tens of degrees shift every cell the same way (the
        mean of ``1 - cos e`` and of ``sin e`` is of the order of their spread), an error
        that scatter-based inflation cannot bound (on case-A frames the errors were tens of
        standard deviations, up to a hundred). The inlier cut can hide the problem: off-plane cells whose
        ``delta`` exceeds half the ambiguity period get the wrong cycles and fail the Doppler
        gate, and RANSAC keeps the largest consistent band, which for ``v_n != 0`` lies
        around the elevation where ``delta`` is stationary (``tan e = v_n / v_b``), biased by
        ``delta`` there with small residuals. So the phase fit must also keep at least
        ``plane_min_inlier_fraction`` of the cells measured (checked where the cells are cut,
        :func:`_off_plane_share`; near-plane frames keep 75-100 %, case-A frames 15-45 %).

        Not detected: the common part of ``delta``. Targets that all sit at about one elevation
        (a tilted mounting), or in a narrow band off the plane while the radar moves along the
        normal, bias the velocity without widening the residuals; only the stated
        ``plane_elevation_max_deg`` (and a small ``v_n``) bound that error (docs/linear_arrays.md).
        """
        from scipy.stats import chi2

        cfg = self.config
        inl = fit.inliers
        n_in = int(np.count_nonzero(inl))
        dof = max(n_in - a.shape[1], 1)
        s2 = np.sin(np.deg2rad(cfg.plane_elevation_max_deg)) ** 2
        u_b = np.clip(a[inl, 0], 0.0, 1.0)
        spread = (u_b - np.sqrt(np.maximum(u_b**2 - s2, 0.0))) * abs(float(fit.x[0]))  # d_k
        variance = cfg.cell_floor_mps**2 / weights[inl] + spread**2 / 4
        statistic = float(np.sum(fit.residuals[inl] ** 2 / variance))
        bound = float(chi2.isf(cfg.plane_false_alarm, dof))
        reason = None
        if statistic > bound:
            reason = (
                f"targets off the array's plane: the phase residuals are {np.sqrt(statistic / dof):.1f} times "
                f"the cells' noise model (chi2 {statistic:.0f} over {dof} dof, above {bound:.0f} at false alarm "
                f"{cfg.plane_false_alarm:g}; plane_elevation_max_deg = {cfg.plane_elevation_max_deg:g})"
            )
        return PlaneCheck(statistic, dof, bound, n_in, int(n_cells), reason)

    def _claims_rotation(
        self, omega: NDArray[np.float64], omega_cov: NDArray[np.float64], inliers: NDArray[np.bool_],
        linear: bool = False,
    ) -> tuple[bool, str]:
        """Whether the frame may claim its fitted rotation, and why (not); ``linear``: the one rate
        about a linear array's plane normal, one equation per cell."""
        cfg = self.config
        n_in = int(np.count_nonzero(inliers))
        if cfg.rotation == "kabsch":
            n_min = 3
        else:
            n_min = cfg.min_rotation_inliers
        if n_in < n_min:
            return False, f"{n_in} rotation inliers, fewer than {n_min}"
        if not np.all(np.isfinite(omega)) or not np.all(np.isfinite(omega_cov)):
            return False, "non-finite rotation fit"
        if cfg.max_rate_radps is not None and float(np.max(np.abs(omega))) > cfg.max_rate_radps:
            return False, f"implausible rate {float(np.max(np.abs(omega))):.1f} rad/s"
        if cfg.max_rate_std_radps is not None:
            from scipy.stats import chi2

            dof = max(n_in - 1, 1) if linear else max(2 * n_in - 3, 1)
            std = float(np.sqrt(max(np.max(np.linalg.eigvalsh(omega_cov)), 0.0) * dof / chi2.ppf(0.05, dof)))
            if std > cfg.max_rate_std_radps:
                return False, f"rate uncertainty {std:.3f} rad/s above {cfg.max_rate_std_radps}"
        return True, "claimed"

    def _rotation(
        self,
        dirs0: NDArray[np.float64],
        dirs1: NDArray[np.float64],
        ranges0: NDArray[np.float64],
        ranges1: NDArray[np.float64],
        velocity: NDArray[np.float64],
        omega: NDArray[np.float64],
        dt: float,
        rng: np.random.Generator,
        static: NDArray[np.bool_],
        normal: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """omega, its covariance, d omega / d v and the inliers, from the cells deemed static
        (directions and ranges from the origin, the point whose velocity is v).

        With ``normal`` (a linear array's plane normal n) only the in-plane turn of each
        direction is measured: along ``t = n x u`` the rate equation reads
        ``t . du/dt + t . P v / R = -n . omega``, one equation per cell in the one rate
        ``omega_n``; then omega is ``n omega_n``, its covariance (1, 1) and d omega_n / d v (1, 3).
        """
        idx = np.flatnonzero(static)
        ranges_c = (ranges0[idx] + ranges1[idx]) / 2
        n_cells = dirs0.shape[0]
        if self.config.rotation == "kabsch":  # Eq. 28 at u0 and u1
            p0 = dirs0[idx] * ranges0[idx][:, None]
            p1 = dirs1[idx] * ranges1[idx][:, None]
            r_points = kabsch(p0, p1)
            omega = rotation_to_euler(r_points.T) / dt  # Eq. 29-30
            q = p0 - p0.mean(axis=0)
            a = skew(q) * dt
            resid = (p1 - p1.mean(axis=0)) - q - a @ omega
            normal = np.einsum("kji,kjl->il", a, a)
            sigma2 = np.sum(resid**2) / max(2 * idx.size - 3, 1)
            inliers = np.zeros(n_cells, dtype=bool)
            inliers[idx] = True
            return omega, sigma2 * np.linalg.inv(normal), np.zeros((3, 3)), inliers
        # Direction rates seen from the origin, which moves at v.
        a, y, dy_dv = direction_rate_system(dirs0[idx], dirs1[idx], ranges_c, velocity, dt)
        if normal is not None:  # t . ([u]_x omega) = omega . (t x u) = -n . omega
            mid = dirs0[idx] + dirs1[idx]
            t = np.cross(normal, mid / np.linalg.norm(mid, axis=1, keepdims=True))
            a = np.einsum("kj,kjl->kl", t, a)[:, None, :] @ normal[:, None]  # (k, 1, 1), about -1
            y = np.einsum("kj,kj->k", t, y)[:, None]
            dy_dv = np.einsum("kj,kjl->kl", t, dy_dv)[:, None, :]
            fit = self._fit(a, y, rng, 1, 1.0, None)
            inl = fit.inliers
            sens = np.linalg.solve(fit.normal_matrix, np.einsum("kji,kjl->il", a[inl], dy_dv[inl]))
            inliers = np.zeros(n_cells, dtype=bool)
            inliers[idx[inl]] = True
            return normal * fit.x[0], fit.covariance, sens, inliers
        fit = self._fit(a, y, rng, 2, 2.0, None)
        inl = fit.inliers
        # d omega / d v = (A^T A)^-1 sum_k A_k^T dy_k/dv over the inliers
        sens = np.linalg.solve(fit.normal_matrix, np.einsum("kji,kjl->il", a[inl], dy_dv[inl]))
        inliers = np.zeros(n_cells, dtype=bool)
        inliers[idx[inl]] = True
        return fit.x, fit.covariance, sens, inliers


@dataclass(frozen=True)
class PlaneCheck:
    """A linear array's test of its plane assumption on one frame (:meth:`YuanEstimator._plane_check`)."""

    statistic: float
    """Sum of the phase fit's squared inlier residuals over their modelled variances."""
    dof: int
    """Degrees of freedom, inliers minus the 2 fitted components."""
    bound: float
    """``chi2.isf(plane_false_alarm, dof)``: the statistic's largest accepted value."""
    n_inliers: int
    """Cells in the phase fit."""
    n_cells: int
    """Cells measured (valid angles)."""
    reason: str | None
    """Why the frame is invalid; None when it passes."""

    @property
    def inlier_fraction(self) -> float:
        """``n_inliers / n_cells``."""
        return self.n_inliers / max(self.n_cells, 1)


def _off_plane_share(n_agree: int, n_measured: int, what: str, cfg: YuanConfig) -> str | None:
    """Why a linear array's frame is invalid when only ``n_agree`` of its ``n_measured`` cells
    ``what`` (fewer than ``cfg.plane_min_inlier_fraction``); None when enough do."""
    if n_agree >= cfg.plane_min_inlier_fraction * n_measured:
        return None
    return (
        f"targets off the array's plane: only {n_agree} of {n_measured} cells {what} "
        f"({100 * n_agree / max(n_measured, 1):.0f} %, fewer than {100 * cfg.plane_min_inlier_fraction:.0f} %; "
        f"plane_elevation_max_deg = {cfg.plane_elevation_max_deg:g})"
    )


def _observed(a: NDArray[np.float64], basis: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """Rows ``a`` (..., 3) in the observed components ``a @ basis`` (..., m); as they are without a basis."""
    return a if basis is None else a @ basis


def _lift(x: NDArray[np.float64], basis: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """Observed components x (m,) as a 3-vector ``basis @ x`` (exactly 0 off the basis); x without one."""
    return x if basis is None else basis @ x


def _linear_covariance(
    claimed: bool,
    omega: NDArray[np.float64],
    v_cov: NDArray[np.float64],
    v_to_omega: NDArray[np.float64],
    omega_v: NDArray[np.float64],
    omega_cov: NDArray[np.float64],
    plane: LinearArrayPlane,
    rate_prior_std_radps: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A linear array's angular velocity and (6, 6) covariance from its in-plane fits.

    ``v_cov`` (2, 2) is the covariance of the in-plane components ``(v_b, v_a)``,
    ``v_to_omega`` (2, 3) their sensitivity to omega, ``omega_v`` (1, 3) that of the rate
    ``omega_n`` about the plane normal to v and ``omega_cov`` (1, 1) its fit's covariance. The
    rates about the in-plane axes are never fitted: their rotation term enters the velocity
    covariance with ``rate_prior_std_radps``. A claimed ``omega_n`` is coupled with the velocity
    as the planar case's (step 8 of :meth:`YuanEstimator._estimate`); an unclaimed one is 0. The velocity normal to the plane and the
    unfitted rates get 0 and :data:`UNOBSERVED_VARIANCE` (plus nothing else on those axes).
    """
    basis, n = plane.basis, plane.normal
    perp = np.eye(3) - np.outer(n, n)  # the in-plane rotation axes, never observed
    j_perp = v_to_omega @ perp
    v_cov = v_cov + rate_prior_std_radps**2 * j_perp @ j_perp.T
    cov = np.zeros((6, 6))
    if claimed:
        j_n = v_to_omega @ n[:, None]  # (2, 1)
        s_n = omega_v @ basis  # (1, 2)
        k_inv = np.linalg.inv(np.block([[np.eye(2), -j_n], [-s_n, np.eye(1)]]))
        joint = k_inv @ np.block([[v_cov, np.zeros((2, 1))], [np.zeros((1, 2)), omega_cov]]) @ k_inv.T
        lift = np.zeros((6, 3))
        lift[:3, :2], lift[3:, 2] = basis, n
        cov = lift @ ((joint + joint.T) / 2) @ lift.T
        cov[3:, 3:] += UNOBSERVED_VARIANCE * perp
    else:
        omega = np.zeros(3)
        v3 = basis @ v_cov @ basis.T
        cov[:3, :3] = (v3 + v3.T) / 2
        cov[3:, 3:] = UNOBSERVED_VARIANCE * np.eye(3)
    cov[:3, :3] += UNOBSERVED_VARIANCE * np.outer(n, n)
    return omega, cov


def _direction_rates_squared(
    u_eff: NDArray[np.float64], ranges_m: NDArray[np.float64], velocity: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(k,) squared direction rate ``|v - (u . v) u|^2 / R^2`` of each cell [(rad/s)^2]."""
    u = u_eff / np.linalg.norm(u_eff, axis=1, keepdims=True)
    perp = velocity[None, :] - (u @ velocity)[:, None] * u
    return np.sum(perp**2, axis=1) / np.maximum(ranges_m, 1e-6) ** 2


_RATE_LOG_MAX = 1.0
"""Upper end of the search in log10 of rho over its unit: the rate part at most 10 times the
base part on average (beyond, a single fast cell with a large residual can take all of it: on
a noiseless case-A frame the Hann fit's spread then lost the window choice to 'none',
``tests/test_yuan.py::test_a_single_fast_cell_does_not_take_the_rate_growth``)."""

_RATE_LR_THRESHOLD = 2.71
"""Twice the log-likelihood gain a growth rho > 0 must bring over rho = 0 to be used: the 95 %
point of the boundary mixture ``(chi2(0) + chi2(1)) / 2`` (with constant variances, a rho > 0
is then chosen on about 5 % of frames)."""


def direction_rate_variance_ratio(
    residuals: NDArray[np.float64], base_variance: NDArray[np.float64], rates2: NDArray[np.float64],
    leverage: NDArray[np.float64],
) -> float:
    """Growth ``rho`` of a cell's variance with its squared direction rate, from residuals.

    The cells' variances are modelled as ``s^2 (c_k + rho q_k)`` (docs/method.md, Eq. (M72)):
    ``c_k`` the thermal-plus-floor part in the weights' relative units, ``q_k`` the squared
    direction rate, ``s^2`` a common scale. ``rho`` maximises the profile likelihood of the
    inliers' residuals ``r_k`` (the scale at its optimum for each ``rho``), each squared
    residual divided by ``1 - h_k`` (the share of its own variance a least-squares fit leaves
    in it) so that the cells that decide the fit (high leverage) are not taken as precise
    because the fit passes close to them:

        rho = argmin  sum_k log(c_k + rho q_k) + n log(mean_k r_k^2 / ((1 - h_k)(c_k + rho q_k)))

    over rho >= 0 (a bounded search in log rho from 1e-4 to 10 times the rho at which the rate
    part equals the base part on average); a rho > 0 is kept only when it raises twice the
    log-likelihood by more than 2.71 over rho = 0 (the boundary mixture's 95 % point), so that
    cells with constant variances keep their weights on about 19 frames in 20.

    Parameters
    ----------
    residuals : (n,) array
        Residuals of the inliers of a weighted fit.
    base_variance : (n,) array
        Their relative variances without the rate term (1 / weight), positive.
    rates2 : (n,) array
        Their squared direction rates [(rad/s)^2].
    leverage : (n,) array
        Diagonal of the weighted fit's hat matrix, in [0, 1).

    Returns
    -------
    float
        ``rho`` in relative-variance units per (rad/s)^2 (0 when the residuals do not grow with
        the rate significantly, when every cell's rate is 0, or with fewer than 8 residuals).
    """
    q_mean = float(np.mean(rates2))
    if residuals.size < 8 or not q_mean > 0:
        return 0.0
    r2 = residuals**2 / np.clip(1.0 - leverage, 0.05, 1.0)
    unit = float(np.median(base_variance)) / q_mean  # rho at which the rate part equals the base, on average

    def nll(log_ratio: float) -> float:
        var = base_variance + (unit * 10.0**log_ratio) * rates2
        return float(np.sum(np.log(var)) + residuals.size * np.log(np.mean(r2 / var) + 1e-300))

    found = minimize_scalar(nll, bounds=(-4.0, _RATE_LOG_MAX), method="bounded", options={"xatol": 1e-3})
    gain = nll(-np.inf) - float(found.fun)
    return unit * 10.0 ** float(found.x) if gain > _RATE_LR_THRESHOLD else 0.0


def rate_weights(
    weights: NDArray[np.float64], rates2: NDArray[np.float64], fit: RobustFit, a: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Relative weights ``1 / (c_k + rho q_k)`` (k,) with ``rho`` from ``fit``'s inliers
    (:func:`direction_rate_variance_ratio`), rescaled to at most 1 (``c_k = 1 / weights``), and
    each cell's direction-rate standard deviation in the same relative units (k,): times the
    refitted residual scale sigma, ``sqrt(rho q_k)`` in m/s (zeros when ``rho`` is 0)."""
    inl = fit.inliers
    base = 1.0 / weights
    resid = fit.residuals[inl]
    a_in, w_in = a[inl], weights[inl]
    leverage = w_in * np.einsum("ij,jk,ik->i", a_in, np.linalg.inv(fit.normal_matrix), a_in)
    rho = direction_rate_variance_ratio(resid, base[inl], rates2[inl], leverage)
    if rho == 0.0:
        return weights, np.zeros_like(weights)
    new = 1.0 / (base + rho * rates2)
    top = float(new.max())
    return new / top, np.sqrt(rho * rates2 * top)


def _with_disagreement(chosen: EgoMotion, other: EgoMotion) -> EgoMotion:
    """``chosen`` with the disagreement of ``other`` (the same frame through the other window)
    added to its velocity covariance.

    Picking the estimate whose fit claims the smaller spread favours covariances that are
    small by chance. Two estimates of the same velocity differ by d = v_c - v_o; half of
    ``d d^T`` is added to the chosen covariance (the spread of two draws about their mean),
    which leaves agreeing pairs nearly unchanged and inflates those whose windows disagree.
    """
    d = chosen.velocity_mps - other.velocity_mps
    cov = np.array(chosen.covariance)
    cov[:3, :3] += np.outer(d, d) / 2
    return EgoMotion(
        chosen.time_s, chosen.velocity_mps, chosen.angular_velocity_radps, cov, chosen.n_detections, True,
        chosen.method, {**chosen.diagnostics, "window_disagreement_mps": d},
    )


def _scale_factor(dof: int, quantile: float | None) -> float:
    """Factor on a residual variance estimated from ``dof`` degrees of freedom: its upper
    confidence bound ``dof / chi2_q(dof)`` for a quantile q, or with None the t-distribution's
    ``dof / (dof - 2)`` (the mean squared error of an estimate scaled by an estimated
    variance; ``dof / chi2_0.05(dof)`` for dof <= 2, where that is infinite)."""
    from scipy.stats import chi2

    if quantile is None and dof > 2:
        return dof / (dof - 2)
    return float(dof / chi2.ppf(0.05 if quantile is None else quantile, dof))


def _velocity_spread(result: EgoMotion) -> float:
    """Upper 95 % confidence bound of sqrt(trace) of the velocity fit's covariance (inf when invalid).

    The fit's own covariance (``diagnostics["fit_velocity_covariance"]``, residual scatter
    only), not the reported one, which adds errors common to all cells.

    The covariance scales with a residual variance estimated from ``n - 3`` degrees of
    freedom; a fit of few cells can claim a small one by chance, so results are compared by
    ``sqrt(trace C_v) * sqrt(dof / chi2_0.05(dof))`` (x16 at 1 degree of freedom, x1.3 at 29).
    """
    if not result.valid:
        return float("inf")
    from scipy.stats import chi2

    dof = max(int(result.diagnostics.get("velocity_inliers", 4)) - 3, 1)
    cov = np.asarray(result.diagnostics.get("fit_velocity_covariance", result.covariance[:3, :3]))
    return float(np.sqrt(np.trace(cov) * dof / chi2.ppf(0.05, dof)))


class _PresetYuan(YuanEstimator):
    """A :class:`YuanEstimator` whose defaults are a named preset (options still override)."""

    PRESET: dict[str, Any] = {}

    def __init__(self, config: YuanConfig | None = None, **options: Any) -> None:
        merged = {**self.PRESET, **options} if config is None else options
        super().__init__(build_config(type(self).__name__, YuanConfig, config, merged))


@register_estimator("yuan-pattern-search")
class YuanPatternSearchEstimator(_PresetYuan):
    """The paper's solvers on this pipeline: generalized pattern search for the angles
    (Eq. 24, phase pinned to element 0) and for the translation (Eq. 27).

    Takes the same ``config`` / ``**options`` as :class:`YuanEstimator`; the options
    override the preset, a ``config`` replaces it.
    """

    PRESET = {"solver": "pattern-search", "angle_cost": "eq24"}


@register_estimator("yuan-paper")
class YuanPaperEstimator(_PresetYuan):
    """Algorithm 2 as the paper states it: no window, Eq. 24 angles and Eq. 27 translation by
    pattern search, ambiguity from each cell's Doppler bin, Kabsch rotation, and none of the
    corrections of docs/method.md sections 4.9-4.17 (phase centre, carrier, time alignment, cell and
    frame gates).

    Takes the same ``config`` / ``**options`` as :class:`YuanEstimator`; the options
    override the preset, a ``config`` replaces it.
    """

    PRESET = {
        "solver": "pattern-search",
        "angle_cost": "eq24",
        "window": "none",
        "rotation": "kabsch",
        "ambiguity": "cell",
        "phase_centre_correction": False,
        "time_alignment": False,
        "span_detection": False,
        "line_of_sight_compensation": False,
        "range_migration_compensation": False,
        "carrier_correction": False,
        "sidelobe_margin_db": None,
        "max_fit_loss": None,
        "doppler_gate_mps": float("inf"),
        "doppler_gate_bins": float("inf"),
        "coarse_threshold_bins": float("inf"),
        "max_doppler_disagreement": None,
        "max_rate_radps": None,
        "rate_weighting": False,
        "rate_error_shared": False,
        "leakage_weighting": False,
    }

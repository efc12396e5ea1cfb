"""The proposed estimator: 3-D ego-motion from one raw frame (Yuan et al. 2023, Algorithm 2).

``YuanEstimator.process_frame`` follows the paper's steps; the corrections that decide
mm/s accuracy (docs/method.md sections 4.10-4.17) are named steps with a switch each in
:class:`YuanConfig`, so their effect can be measured.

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

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from radar_odom.array import ArrayGeometry
from radar_odom.dsp.angles import AngleConfig, LinearArrayPlane, estimate_angles, linear_array_plane, steering_vectors
from radar_odom.dsp.cfar import CfarConfig, ca_cfar_2d, os_cfar_2d, suppress_sidelobes
from radar_odom.dsp.range_doppler import (
    effective_carrier_hz,
    interpolate_peaks,
    range_profiles,
    reference_spectrum,
    values_at_frequency,
)
from radar_odom.egomotion.base import UNOBSERVED_VARIANCE, EgoMotion, build_config, register_estimator
from radar_odom.egomotion.robust import RobustFit, plain_linear_fit, robust_linear_fit
from radar_odom.egomotion.rotation import direction_rate_system, kabsch, skew
from radar_odom.egomotion.translation import (
    ambiguity_period_mps,
    aperture_effective_directions,
    combined_phase_difference,
    locate_scatterers,
    pattern_search_velocity,
    resolve_ambiguity,
    rotation_arms_m,
)
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.frame import Frame
from radar_odom.motion import rotation_to_euler
from radar_odom.radar import SPEED_OF_LIGHT_MPS, RadarConfig

__all__ = [
    "YuanConfig",
    "YuanEstimator",
    "CellMeasurements",
    "CellConfig",
    "CellExtractionError",
    "DetectedCells",
    "measure_cells",
]

class _Stopwatch:
    """Wall time per named stage, accumulated over the calls."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self._t
        self._t = now


_DEAD_CHANNEL_POWER = 1e-6
"""A channel whose mean power is below this share of the median channel's is dead."""


@dataclass(frozen=True)
class YuanConfig:
    """Settings of the proposed estimator.

    Raises
    ------
    ConfigError
        If a count is not a positive integer, ``min_detections < 4``, or a choice field holds
        an unknown value.
    """

    group_length: int = 64
    """Chirps per group, N_l."""
    first_group: int = 0
    """First chirp of the first group, u0."""
    separation: int | None = None
    """u1 - u0 in chirps; None: as far apart as the frame allows (n_chirps - N_l - u0)."""
    solver: Literal["fast", "pattern-search"] = "fast"
    """``fast``: grid + Newton angles, least-squares translation. ``pattern-search``: the
    paper's generalized pattern search for both angles (Eq. 24) and translation (Eq. 27)."""
    rotation: Literal["direction-rates", "kabsch"] = "direction-rates"
    """``kabsch``: the paper's Kabsch on the two groups' point clouds (Eq. 28-30).
    ``direction-rates``: a robust fit of omega from each cell's direction change,
    ``du/dt = -P v / R - omega x u``, given the translation (docs/method.md, Eq. (M44))."""
    ambiguity: Literal["fit", "cell"] = "fit"
    """Integer cycles of the phase difference from each cell's own Doppler bin (``cell``, the
    paper) or from a robust Doppler velocity fit over all cells, then the fine fit (``fit``)."""
    window: Literal["auto", "none", "hann"] = "auto"
    """Window of the range-Doppler spectra. ``auto``: Hann, and also none when the Hann
    estimate is uncertain (see :meth:`YuanEstimator.process_frame`). The paper uses none; a
    Hann window lowers the
    sidelobes through which other scatterers leak into a cell and tilt its direction."""
    cfar: CfarConfig = field(default_factory=CfarConfig)
    """Detection on the reference channel's range-Doppler power at u0."""
    detection: Literal["reference", "summed-os"] = "reference"
    """Detector and power map (see :attr:`CellConfig.detection`)."""
    sidelobe_margin_db: float | None = 3.0
    """Drop detections that can be range or Doppler sidelobes of stronger ones (see
    :func:`~radar_odom.dsp.cfar.suppress_sidelobes`); None keeps every CFAR detection."""
    max_fit_loss: float | None = 5e-3
    """Cells whose best single plane wave leaves more than this share of their energy
    unexplained (or 5 / SNR, if larger) hold several scatterers and are not used; None
    keeps them for the robust fits to sort out."""
    dynamic_range_db: float = 100.0
    """Detections more than this below the strongest are ignored (numerical leakage)."""
    angle_cost: Literal["eq24", "free-phase"] = "free-phase"
    """Angle cost: the paper's Eq. 24 (phase pinned to element 0) or with a free common phase,
    which removes the near-field tilt of the pinned fit (see :class:`~radar_odom.dsp.angles.AngleConfig`)."""
    angle_grid_points: int = 64
    """Grid points per direction-cosine axis for the global angle search."""
    max_detections: int = 400
    """At most this many detections, the strongest."""
    min_detections: int = 6
    """Fewer usable cells make the result invalid."""
    min_inliers: int = 6
    """Fewer cells consistent with the fitted velocity make the result invalid: a fit of 4
    or 5 cells has too few degrees of freedom to vouch for itself."""
    phase_centre_correction: bool = True
    """Refer directions and ranges to the origin through the real apertures and use the exact
    effective directions and rotation arms of each cell (docs/method.md section 4.11; see
    :mod:`radar_odom.egomotion.translation`)."""
    transmitter_correction: bool = True
    """Use where the transmitters physically are; False models the array as one transmitter
    at the origin and a receiver at each virtual position (exact only for such arrays)."""
    auto_window_max_std_mps: float = 1e-3
    """With ``window="auto"``: a Hann estimate whose velocity standard deviation
    ``sqrt(trace(C_v))`` is at most this is kept without trying the unwindowed one [m/s]."""
    carrier_correction: bool = True
    """Scale each cell's angles and radial velocity by its effective carrier, which the
    residual video phase lowers by ``mu tau`` (8.3 MHz at 20 m)."""
    time_alignment: bool = True
    """Use the mean of the two groups' directions (the phase measures the midpoint)."""
    span_detection: bool = True
    """Detect and measure the cells on one long group of every chirp the two groups span (the
    finer Doppler bins separate scatterers that share a short group's bin), the groups'
    values taken at each cell's own frequency (see :attr:`CellConfig.span_detection`);
    False: detect on the first group (the paper)."""
    robust: bool = True
    """Robust fits (RANSAC / least median of squares, then least squares on inliers);
    False: plain least squares over all cells."""
    coarse_threshold_mps: float = 0.3
    """RANSAC inlier threshold of the Doppler-bin velocity fit [m/s], at most
    ``coarse_threshold_bins`` of the detection group's Doppler bin."""
    coarse_threshold_bins: float = 0.2
    """The same threshold as a share of the detection group's Doppler bin (0.3 m/s is a fifth
    of a 64-chirp bin on the built-in radar; the 256-chirp long group's bins are four times
    finer, and so are its values)."""
    doppler_gate_mps: float = 0.15
    """A cell is used only when its phase-difference value of u . v lies within this of the
    one from its own interpolated Doppler bin [m/s] (a tenth of a 64-chirp bin), and within
    ``doppler_gate_bins`` of the detection group's Doppler bin."""
    covariance_scale_quantile: float | None = None
    """The fits' residual variance (from n - 3 degrees of freedom) enters the reported
    covariance raised to its upper confidence bound ``nu / chi2_q(nu)`` with this q (0.05:
    the 95 % bound, x2.5 at 10 degrees of freedom); None: the t-distribution's
    ``nu / (nu - 2)``, which makes the expected NEES right rather than bounded."""
    doppler_gate_bins: float = 0.05
    """The same gate as a share of the detection group's Doppler bin. On the long group
    (``span_detection``) a single scatterer's interpolated Doppler is good to about 1 % of a
    bin; a cell whose short groups mix scatterers that the long group resolves has a phase
    value that departs from it by more (0.05 of a 256-chirp bin is 19 mm/s on the built-in
    radar)."""
    fine_threshold_mps: float = 0.03
    """RANSAC inlier threshold of the phase-difference velocity fit [m/s]."""
    max_doppler_disagreement: float | None = 25.0
    """Largest squared Mahalanobis distance between the phase-difference velocity and the
    Doppler-bin velocity (with the sum of their covariances) for the phase velocity to be
    kept, unless they are also within ``doppler_disagreement_floor_mps`` of each other;
    beyond both, the frame
    reports the Doppler-bin velocity and ``diagnostics["velocity_source"] = "doppler"``.
    25 is far in the tail of chi^2(3) (p ~ 2e-5). None turns the gate off."""
    max_rate_radps: float | None = 10.0
    """A fitted rotation rate above this about any axis [rad/s] marks the rotation fit as
    failed: the frame reports its velocity, angular velocity 0 and a variance of
    :data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE` (``diagnostics["rotation_claimed"]
    = False``), and the rate corrects nothing. 10 rad/s turns the line of sight by 0.04 rad between the default groups, far
    beyond road vehicles; None keeps every fit."""
    doppler_bias_mps: float = 0.015
    """Bias of one cell's sub-bin Doppler ``u . v`` that does not average out over cells [m/s]
    (the interpolation bias of a 64-chirp group, a few cm/s at most), for the covariance of the
    Doppler-bin velocity that a frame reports when the phase velocity fails the gate. Fitted
    on scene1 frames (100-399, every 10th)."""
    min_rotation_inliers: int = 8
    """A frame claims a rotation only when at least this many cells back its direction-rate
    fit (a few cells holding several scatterers can agree on a wrong rotation)."""
    max_rate_std_radps: float | None = 0.05
    """A frame claims a rotation only when the largest standard deviation of its rates, raised
    to the upper 95 % confidence bound of a residual scale from ``2 n - 3`` degrees of freedom
    (as :func:`_velocity_spread`), is at most this [rad/s]. Otherwise the rotation is declared
    unobserved: 0 with :data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE`
    (``diagnostics["rotation_claimed"] = False``). None: no bound."""
    rate_prior_std_radps: float = 0.5
    """Rotation rate (1 sigma per axis) assumed when the frame claims none [rad/s]: the rotation
    term ``u . (omega x p_c) / 2`` is then not removed and enters the velocity covariance with
    this rate (a car's yaw rate rarely exceeds 0.5 rad/s)."""
    cell_floor_mps: float = 3e-3
    """Model error of one cell's phase-difference ``u . v`` beyond its thermal noise (cells
    holding several scatterers, leakage of neighbours) [m/s]; with the thermal part from the
    cell's SNR it sets the cell's relative weight (modelling errors dominate at 20 dB, so a
    floor well above the thermal part keeps strong cells, often several scatterers, from
    dominating)."""
    common_error_mps: float = 2e-3
    """Error shared by every cell's ``u . v`` (calibration, timing, a common bias of the
    synthetic targets) [m/s]: it does not average out over cells and enters the velocity
    covariance as ``G 1 1^T G^T common_error^2``, G the weighted fit's gain. Fitted on scene1
    frames (100-399, every 10th), checked on scene2 and case A."""
    doppler_disagreement_floor_mps: float = 0.15
    """Phase and Doppler-bin velocities closer than this [m/s] always pass the gate above: the
    sub-bin Doppler of a 64-chirp group has a bias of a few cm/s that its covariance does not
    carry (in sparse scenes the gate would otherwise reject good phase velocities)."""
    plane_elevation_max_deg: float = 3.0
    """Linear arrays only: the stated assumption that every target lies within this elevation
    of the plane of the array axis and the boresight [deg]. A cell at elevation ``eps`` has a
    boresight component ``sqrt(u_b^2 - sin^2 eps)`` instead of the assumed ``u_b``, an error of
    about ``v_b (1 - cos eps)`` in its ``u . v``, the same sign for every cell; the covariance
    carries the velocity error of all cells at this elevation (7 mm/s at 5 m/s for 3 deg)."""
    plane_false_alarm: float = 1e-3
    """Linear arrays only: false-alarm probability of the frame's test of the plane assumption,
    a chi-square test of the phase fit's residuals against the cells' noise model (see
    :meth:`YuanEstimator._plane_check`); a frame that fails it is invalid."""
    plane_min_inlier_fraction: float = 0.5
    """Linear arrays only: the phase fit must keep at least this share of the cells measured
    (valid angles), else the frame is invalid: off-plane targets that the Doppler gate and the
    inlier cut reject can leave a consistent but biased subset (docs/linear_arrays.md)."""
    seed: int = 0
    """Seed of the random minimal sets (results are reproducible)."""

    def __post_init__(self) -> None:
        for name in (
            "group_length", "min_detections", "max_detections", "angle_grid_points", "min_inliers",
            "min_rotation_inliers",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"YuanConfig.{name} must be a positive integer, got {value!r}")
        if not isinstance(self.first_group, int) or self.first_group < 0:
            raise ConfigError(f"YuanConfig.first_group must be a non-negative integer, got {self.first_group!r}")
        if self.separation is not None and (not isinstance(self.separation, int) or self.separation < 1):
            raise ConfigError(f"YuanConfig.separation must be a positive integer or None, got {self.separation!r}")
        if self.max_doppler_disagreement is not None and not (
            isinstance(self.max_doppler_disagreement, (int, float)) and self.max_doppler_disagreement > 0
        ):
            raise ConfigError(
                f"YuanConfig.max_doppler_disagreement must be a positive number or None, got {self.max_doppler_disagreement!r}"
            )
        if self.max_rate_radps is not None and not (
            isinstance(self.max_rate_radps, (int, float)) and self.max_rate_radps > 0
        ):
            raise ConfigError(f"YuanConfig.max_rate_radps must be a positive number or None, got {self.max_rate_radps!r}")
        if self.max_rate_std_radps is not None and not (
            isinstance(self.max_rate_std_radps, (int, float)) and self.max_rate_std_radps > 0
        ):
            raise ConfigError(
                f"YuanConfig.max_rate_std_radps must be a positive number or None, got {self.max_rate_std_radps!r}"
            )
        if not (isinstance(self.plane_elevation_max_deg, (int, float)) and 0 <= self.plane_elevation_max_deg < 90):
            raise ConfigError(
                f"YuanConfig.plane_elevation_max_deg must be in [0, 90) deg, got {self.plane_elevation_max_deg!r}"
            )
        if not (isinstance(self.plane_false_alarm, (int, float)) and 0 < self.plane_false_alarm < 1):
            raise ConfigError(f"YuanConfig.plane_false_alarm must be in (0, 1), got {self.plane_false_alarm!r}")
        if not (isinstance(self.plane_min_inlier_fraction, (int, float)) and 0 <= self.plane_min_inlier_fraction <= 1):
            raise ConfigError(
                f"YuanConfig.plane_min_inlier_fraction must be in [0, 1], got {self.plane_min_inlier_fraction!r}"
            )
        for name in (
            "rate_prior_std_radps", "cell_floor_mps", "common_error_mps", "doppler_bias_mps", "coarse_threshold_bins",
            "doppler_gate_bins",
        ):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not value >= 0:
                raise ConfigError(f"YuanConfig.{name} must be a non-negative number, got {value!r}")
        if self.min_detections < 4:
            raise ConfigError(f"YuanConfig.min_detections must be at least 4, got {self.min_detections}")
        q = self.covariance_scale_quantile
        if q is not None and (isinstance(q, bool) or not isinstance(q, (int, float)) or not 0 < q < 1):
            raise ConfigError(f"YuanConfig.covariance_scale_quantile must be None or in (0, 1), got {q!r}")
        for name, choices in (
            ("solver", ("fast", "pattern-search")),
            ("rotation", ("direction-rates", "kabsch")),
            ("ambiguity", ("fit", "cell")),
            ("window", ("auto", "none", "hann")),
            ("detection", ("reference", "summed-os")),
            ("angle_cost", ("eq24", "free-phase")),
        ):
            if getattr(self, name) not in choices:
                raise ConfigError(f"YuanConfig.{name} must be one of {', '.join(choices)}, got {getattr(self, name)!r}")

    @property
    def cells(self) -> "CellConfig":
        """The detection and per-cell measurement settings of steps 0-4 (see :func:`measure_cells`);
        ``window="auto"`` measures with the Hann window."""
        return CellConfig(
            window="hann" if self.window == "auto" else self.window,
            cfar=self.cfar,
            detection=self.detection,
            sidelobe_margin_db=self.sidelobe_margin_db,
            max_fit_loss=self.max_fit_loss,
            dynamic_range_db=self.dynamic_range_db,
            angles=AngleConfig(
                solver="pattern-search" if self.solver == "pattern-search" else "newton",
                grid_points=self.angle_grid_points,
                cost=self.angle_cost,
            ),
            max_detections=self.max_detections,
            min_detections=self.min_detections,
            phase_centre_correction=self.phase_centre_correction,
            transmitter_correction=self.transmitter_correction,
            carrier_correction=self.carrier_correction,
            time_alignment=self.time_alignment,
            span_detection=self.span_detection,
        )

    def groups(self, n_chirps: int) -> tuple[int, int]:
        """(u0, u1) for a frame of ``n_chirps`` chirps; raises if they do not fit.

        Parameters
        ----------
        n_chirps : int
            Chirps per frame, L_d.

        Returns
        -------
        (int, int)
            First chirps u0 < u1 of the two groups (docs/method.md, Eq. (M13)).

        Raises
        ------
        ConfigError
            If ``u1 - u0 < 1`` or the second group runs past the frame (``u1 + N_l > n_chirps``).
        """
        u0 = self.first_group
        sep = n_chirps - self.group_length - u0 if self.separation is None else self.separation
        u1 = u0 + sep
        if sep < 1 or u1 + self.group_length > n_chirps:
            raise ConfigError(
                f"YuanConfig: groups of {self.group_length} chirps at u0={u0} and u1={u1} do not fit in "
                f"{n_chirps} chirps"
            )
        return u0, u1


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


@dataclass(frozen=True)
class CellConfig:
    """Settings of the detection and per-cell measurements (:func:`measure_cells`).

    The proposed estimator's are :attr:`YuanConfig.cells`; the baselines that share its
    detections (point clouds, modified DOA) take the same defaults.

    Raises
    ------
    ConfigError
        If ``window`` is unknown, a count is out of range, or ``cfar`` / ``angles`` have the
        wrong type.
    """

    window: Literal["none", "hann"] = "hann"
    """Window of the range-Doppler spectra (see :attr:`YuanConfig.window`)."""
    cfar: CfarConfig = field(default_factory=CfarConfig)
    """Detection on the reference channel's range-Doppler power of the first group."""
    detection: Literal["reference", "summed-os"] = "reference"
    """``reference``: CA-CFAR on the reference channel's power (the paper). ``summed-os``:
    OS-CFAR (:func:`~radar_odom.dsp.cfar.os_cfar_2d`) on the power summed over the live
    channels (non-coherent integration), which neither masks cells along dense ridges nor
    misses cells in a null of the reference element."""
    sidelobe_margin_db: float | None = 3.0
    """Sidelobe suppression margin without a window [dB]; None keeps every CFAR detection."""
    max_fit_loss: float | None = 5e-3
    """Largest share of a cell's energy that its best plane wave may leave unexplained (or
    5 / SNR, if larger); None keeps every cell."""
    dynamic_range_db: float = 100.0
    """Detections more than this below the strongest are ignored [dB]."""
    angles: AngleConfig = field(default_factory=lambda: AngleConfig(cost="free-phase"))
    """Angle solver and cost (Eq. 22-24)."""
    max_detections: int = 400
    """At most this many detections, the strongest."""
    min_detections: int = 6
    """Fewer detections, or fewer cells with valid angles, raise :class:`CellExtractionError`
    (0: never)."""
    phase_centre_correction: bool = True
    """Refer directions and ranges to the origin through the real apertures, with the exact
    effective directions and rotation arms (docs/method.md section 4.11)."""
    transmitter_correction: bool = True
    """Use the transmitters' real positions (False: one transmitter at the origin)."""
    carrier_correction: bool = True
    """Scale each cell's angles by its effective carrier (residual video phase)."""
    time_alignment: bool = True
    """Direction of a cell: the mean of its groups' directions (else the first group's)."""
    span_detection: bool = True
    """With several groups: detect the cells, and measure their range, Doppler bin and
    direction, on one long group of every chirp from the first group's start to the last
    group's end; each group's values are taken at the cell's own (long-group) frequency. A
    long group's finer Doppler bins separate scatterers that share a short group's bin, so
    dense scenes give more cells that hold one scatterer (docs/method.md section 4.5)."""

    def __post_init__(self) -> None:
        if self.window not in ("none", "hann"):
            raise ConfigError(f"CellConfig.window must be one of none, hann, got {self.window!r}")
        if self.detection not in ("reference", "summed-os"):
            raise ConfigError(f"CellConfig.detection must be one of reference, summed-os, got {self.detection!r}")
        for name, minimum in (("max_detections", 1), ("min_detections", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ConfigError(f"CellConfig.{name} must be an integer >= {minimum}, got {value!r}")
        if not isinstance(self.cfar, CfarConfig) or not isinstance(self.angles, AngleConfig):
            raise ConfigError(
                f"CellConfig.cfar and .angles must be a CfarConfig and an AngleConfig, got "
                f"{type(self.cfar).__name__} and {type(self.angles).__name__}"
            )


class CellExtractionError(EstimationError):
    """A frame gave no usable set of cells; ``n_detections`` says how many there were.

    Parameters
    ----------
    message : str
        What went wrong.
    n_detections : int
        Number of detections (or usable cells) there were; stored as ``n_detections``.
    """

    def __init__(self, message: str, n_detections: int) -> None:
        super().__init__(message)
        self.n_detections = int(n_detections)


@dataclass(frozen=True, eq=False)
class DetectedCells:
    """Detected range-Doppler cells of one frame, measured in each of g chirp groups.

    k cells, g groups of ``length`` chirps starting at ``starts``; arrays are read-only.
    """

    starts: tuple[int, ...]
    """(g,) first chirp of each group."""
    length: int
    """Chirps per group."""
    array: ArrayGeometry
    """The live channels of the frame's array (dead ones left out), in ``values`` order."""
    range_bins: NDArray[np.int64]
    """(k,) detected range bin."""
    doppler_bins: NDArray[np.int64]
    """(k,) detected (unshifted) Doppler bin of the first group."""
    interpolated_range_bins: NDArray[np.float64]
    """(g, k) sub-bin range bin in each group."""
    values: NDArray[np.complex64]
    """(g, k, n_live) the cells' channel values (TDM slot phases removed)."""
    group_directions: NDArray[np.float64]
    """(g, k, 3) unit direction from the origin in each group, corrected to each cell's carrier."""
    coarse_mps: NDArray[np.float64]
    """(k,) u . v from the sub-bin Doppler averaged over the groups [m/s] (minus the radial
    velocity: positive when the range shrinks)."""
    ranges_m: NDArray[np.float64]
    """(k,) range at the groups' mean time, from the origin [m]."""
    wavelengths_m: NDArray[np.float64]
    """(k,) effective wavelength of each cell's phases [m]."""
    directions: NDArray[np.float64]
    """(k, 3) unit direction from the origin (at the groups' mean time with ``time_alignment``)."""
    effective_directions: NDArray[np.float64]
    """(k, 3) ``a`` with ``u . v`` measured as ``a . v + b . omega`` (see
    :func:`~radar_odom.egomotion.translation.aperture_effective_directions`)."""
    phase_centre_m: NDArray[np.float64]
    """(3,) mean virtual position, the first-order phase centre (zeros without
    ``phase_centre_correction``) [m]."""
    power: NDArray[np.float64]
    """(k,) power of the cell on the reference channel of the first group (|Z|^2)."""
    snr_db: NDArray[np.float64]
    """(k,) CFAR signal-to-noise ratio of the cell [dB]."""
    fit_loss: NDArray[np.float64]
    """(k,) largest share of the cell's energy its best plane wave leaves unexplained."""
    group_ranges_m: NDArray[np.float64]
    """(g, k) range from the origin in each group [m]."""
    rotation_arms_m: NDArray[np.float64]
    """(k, 3) ``b`` with ``u . v`` measured as ``a . v + b . omega`` [m] (zeros without
    ``phase_centre_correction``; see :func:`~radar_odom.egomotion.translation.rotation_arms_m`)."""

    def __post_init__(self) -> None:
        for name in (
            "range_bins", "doppler_bins", "interpolated_range_bins", "values", "group_directions",
            "coarse_mps", "ranges_m", "wavelengths_m", "directions", "effective_directions",
            "phase_centre_m", "power", "snr_db", "fit_loss", "group_ranges_m", "rotation_arms_m",
        ):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return int(self.range_bins.shape[0])


def measure_cells(
    frame: Frame, config: CellConfig | None = None, starts: Sequence[int] = (0,), length: int | None = None
) -> DetectedCells:
    """Detect range-Doppler cells of a frame and measure them in one or more chirp groups.

    The proposed estimator's steps 0-4 (docs/method.md sections 4.3-4.11), which the baselines share:
    dead channels are left out; range-Doppler spectra of each group (Eq. 13); CA-CFAR on the
    reference channel's power of the first group, one synthetic target per cell (Eq. 15);
    sub-bin range and Doppler of every cell in every group; angles per cell and group
    (Eq. 22-24), corrected to each cell's effective carrier; cells that fit one plane wave
    badly are dropped.

    Parameters
    ----------
    frame : Frame
        Raw cube with its radar and array.
    config : CellConfig, optional
        Detection and angle settings; default :class:`CellConfig()` (the proposed estimator's).
    starts : sequence of int
        First chirp of each group, the first one is the detection group (e.g. ``(u0, u1)``).
    length : int, optional
        Chirps per group; default all chirps from the last start.

    Returns
    -------
    DetectedCells

    Raises
    ------
    CellExtractionError
        Non-finite samples anywhere in the cube (not only in the groups used), an all-zero
        cube, fewer than 3 live channels, or fewer than ``min_detections`` detections or cells
        with valid angles.
    ConfigError
        Groups that do not fit in the frame, an empty ``starts``, or a ``config`` that is not
        a :class:`CellConfig`.
    DataFormatError
        ``frame`` is not a :class:`~radar_odom.frame.Frame`.
    """
    if not isinstance(frame, Frame):
        raise DataFormatError(f"measure_cells: expected a Frame, got {type(frame).__name__}")
    config = CellConfig() if config is None else config
    if not isinstance(config, CellConfig):
        raise ConfigError(f"measure_cells: config must be a CellConfig, got {type(config).__name__}")
    starts = tuple(int(s) for s in starts)
    if not starts:
        raise ConfigError("measure_cells: starts must name at least one chirp group, got none")
    length = frame.radar.n_chirps - starts[-1] if length is None else int(length)
    return _measure_cells(frame, config, starts, length, _Stopwatch())


def _fold_sum(items: Sequence[NDArray[Any]]) -> NDArray[Any]:
    """``items[0] + items[1] + ...`` in that order (a new array)."""
    total = items[0] + 0 if len(items) == 1 else items[0] + items[1]
    for item in items[2:]:
        total = total + item
    return total


def _measure_cells(
    frame: Frame, cfg: CellConfig, starts: tuple[int, ...], length: int, clock: _Stopwatch,
    allow_linear: bool = False,
) -> DetectedCells:
    """:func:`measure_cells` with a stage timer; ``allow_linear``: a linear array's cells, their
    directions in the plane of its axis and the boresight (the proposed estimator only)."""
    radar = frame.radar
    need = 1 if allow_linear and frame.array.aperture_rank == 1 else 2
    if frame.array.aperture_rank < need:
        raise ConfigError(
            "3-D directions need a virtual array that spans a plane (two angles); got elements "
            f"spanning {frame.array.aperture_rank} dimension(s): a linear array measures one direction cosine"
        )
    # 0. Every sample must be finite (not only those of the groups in use); a cube far from
    # unit scale is rescaled by a power of two (exact) so that its spectra neither overflow
    # nor underflow in float32. Dead channels are left out.
    cube, array = _drop_dead_channels(_conditioned_samples(frame.cube), frame.array)
    if array is None:
        raise CellExtractionError("fewer than 3 live channels", 0)
    if array.aperture_rank < need:
        reason = "collinear: no 3-D directions" if need == 2 else "at one point: no direction"
        raise CellExtractionError(f"the live channels are {reason}", 0)

    # 1-2. Range-Doppler spectra of the groups (Eq. 13), fast time for every channel. With
    # ``span_detection`` the cells are detected and measured on the one long group of every
    # chirp the groups span (their fast-time transforms are slices of its own).
    span = cfg.span_detection and len(starts) > 1
    if span:
        span_length = starts[-1] + length - starts[0]
        long_profiles = range_profiles(cube, radar, starts[0], span_length, cfg.window)
        profiles = [long_profiles[:, s - starts[0] : s - starts[0] + length, :] for s in starts]
        detect_profiles, detect_length = long_profiles, span_length
    else:
        profiles = [range_profiles(cube, radar, start, length, cfg.window) for start in starts]
        detect_profiles, detect_length = profiles[0], length
    # A non-finite sample spreads over every range bin of its chirp: bin 0 shows it.
    if not all(np.all(np.isfinite(prof[:, :, 0])) for prof in profiles):
        raise CellExtractionError("non-finite samples in the chirp groups", 0)
    clock.lap("fft")

    # 3. CFAR on the first group's power, one synthetic target per cell: CA-CFAR on the
    # reference channel (the paper), or OS-CFAR on the power summed over the live channels.
    if cfg.detection == "summed-os":
        power = _fold_sum(
            [np.abs(reference_spectrum(detect_profiles, c, cfg.window)) ** 2 for c in range(cube.shape[0])]
        )
    else:
        power = np.abs(reference_spectrum(detect_profiles, 0, cfg.window)) ** 2
    power[: 1 if cfg.window == "none" else 2, :] = 0.0  # DC leakage, not a scatterer
    if cfg.detection == "summed-os":
        det = os_cfar_2d(power, cfg.cfar, n_integrated=int(cube.shape[0]))
    else:
        det = ca_cfar_2d(power, cfg.cfar)
    if len(det):  # cells far below the strongest are leakage of the spectra, not scatterers
        det = det.subset(det.power >= det.power[0] * 10 ** (-cfg.dynamic_range_db / 10))
    if cfg.sidelobe_margin_db is not None and cfg.window == "none":  # drop copies of strong cells
        det = suppress_sidelobes(det, detect_length, cfg.sidelobe_margin_db, n_range=power.shape[0])
    m, n = det.range_bins[: cfg.max_detections], det.doppler_bins[: cfg.max_detections]
    clock.lap("cfar")
    if m.size < cfg.min_detections:
        raise CellExtractionError(f"{m.size} detections, fewer than {cfg.min_detections}", int(m.size))

    # Sub-bin range and Doppler of each cell in every group, and the cells' channel values.
    if span:
        # Each group's values at the cell's own frequency, measured on the long group (finer
        # Doppler bins separate scatterers that share a short group's bin).
        long_rb, long_db, long_z = interpolate_peaks(detect_profiles, m, n, cfg.window)
        signed_db = np.where(long_db >= span_length / 2, long_db - span_length, long_db)
        coarse = -signed_db * radar.velocity_resolution_mps(span_length)  # u . v = -dR/dt
        at = [values_at_frequency(prof, m, long_db * (length / span_length), cfg.window) for prof in profiles]
        rbs, zs = [a[0] for a in at], [a[1] for a in at]
    else:
        peaks = [interpolate_peaks(prof, m, n, cfg.window) for prof in profiles]
        rbs = [p[0] for p in peaks]
        zs = [p[2] for p in peaks]
        signed_db = _fold_sum([p[1] for p in peaks]) / len(peaks)
        signed_db = np.where(signed_db >= length / 2, signed_db - length, signed_db)
        coarse = -signed_db * radar.velocity_resolution_mps(length)  # u . v = -dR/dt
    clock.lap("cells")
    if array.channel_calibration is not None:  # recorded = ideal x gain
        zs = [z / array.channel_calibration.astype(np.complex64) for z in zs]
        if span:
            long_z = long_z / array.channel_calibration.astype(np.complex64)
    if array.is_tdm:  # each channel's slot adds the Doppler phase of its time offset
        comp = np.exp(-4j * np.pi / radar.wavelength_m * np.outer(coarse, array.channel_time_offsets_s))
        zs = [z * comp for z in zs]
        if span:
            long_z = long_z * comp

    # 4. Angles per cell in every group (Eq. 22-24), and on the long group.
    dirs = [estimate_angles(z, array, radar.wavelength_m, cfg.angles).directions for z in zs]
    long_dir = estimate_angles(long_z, array, radar.wavelength_m, cfg.angles).directions if span else None
    clock.lap("angles")
    ok = np.all(np.isfinite(dirs[0]), axis=1)
    for d in dirs[1:] + ([long_dir] if span else []):
        ok = ok & np.all(np.isfinite(d), axis=1)
    ok = ok & (rbs[0] > 0.5)
    # A cell holding several scatterers fits one plane wave badly: its beam-fit loss
    # 1 - |Y^H Z|^2 / (n |Z|^2) is large (noise alone gives about 1 / SNR). With the long
    # group, its values decide (a short group's values at the cell's frequency still carry
    # the leakage of neighbours the long group resolves).
    snr = 10 ** (det.snr_db[: m.size] / 10)
    if span:
        loss = 1 - _beam_fit(long_z, long_dir, array, radar)
    else:
        loss = 1 - np.minimum.reduce([_beam_fit(z, d, array, radar) for z, d in zip(zs, dirs)])
    if cfg.max_fit_loss is not None:
        ok &= loss <= np.maximum(cfg.max_fit_loss, 5.0 / np.maximum(snr, 1e-12))
    if np.count_nonzero(ok) < cfg.min_detections:
        raise CellExtractionError("too few cells with valid angles", int(np.count_nonzero(ok)))
    m, n, coarse = m[ok], n[ok], coarse[ok]
    rbs, zs, dirs = [rb[ok] for rb in rbs], [z[ok] for z in zs], [d[ok] for d in dirs]
    if span:
        long_rb, long_dir = long_rb[ok], long_dir[ok]
        ranges = long_rb * radar.range_resolution_m
    else:
        ranges = _fold_sum(rbs) / len(rbs) * radar.range_resolution_m
    # Each cell's phases scale with its effective carrier (residual video phase included).
    # (the carrier at the sampled window's centre, :attr:`RadarConfig.sampled_carrier_hz`,
    # when the residual video phase is not corrected).
    carrier = effective_carrier_hz(radar, ranges, cfg.window) if cfg.carrier_correction else np.full(
        ranges.shape, radar.sampled_carrier_hz
    )
    wavelengths = SPEED_OF_LIGHT_MPS / carrier
    dirs = [_rescale_directions(d, radar.sampled_carrier_hz / carrier, array) for d in dirs]
    if span:
        long_dir = _rescale_directions(long_dir, radar.sampled_carrier_hz / carrier, array)

    # Geometry of each cell, referred to the origin: the scatterer that reproduces each
    # group's fitted direction and range through the real apertures, and at the groups' mean
    # time the exact a and b of u . v = a . v + b . omega (translation module, Eq. (*)).
    group_ranges = [rb * radar.range_resolution_m for rb in rbs]
    if cfg.phase_centre_correction:
        tx, rx = _channel_apertures(array, cfg.transmitter_correction)
        points = [locate_scatterers(d, r, tx, rx) for d, r in zip(dirs, group_ranges)]
        centre = (tx + rx).mean(axis=0)
    else:
        points = [d * r[:, None] for d, r in zip(dirs, group_ranges)]
        centre = np.zeros(3)
    group_ranges = [np.linalg.norm(p, axis=1) for p in points]
    dirs = [p / r[:, None] for p, r in zip(points, group_ranges)]
    if span:  # the long group is centred on the groups' mean time
        mid = locate_scatterers(long_dir, ranges, tx, rx) if cfg.phase_centre_correction else long_dir * ranges[:, None]
    else:
        mid = _fold_sum(points) / len(points)
    u = mid if cfg.time_alignment else dirs[0].copy()
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    ranges = np.linalg.norm(mid, axis=1)
    if cfg.phase_centre_correction:
        u_eff = aperture_effective_directions(ranges[:, None] * u, tx, rx)
        arms = rotation_arms_m(ranges[:, None] * u, tx, rx)
    else:
        u_eff, arms = u, np.zeros_like(u)
    return DetectedCells(
        starts=starts,
        length=int(length),
        array=array,
        range_bins=m,
        doppler_bins=n,
        interpolated_range_bins=np.stack(rbs),
        values=np.stack(zs),
        group_directions=np.stack(dirs),
        coarse_mps=coarse,
        ranges_m=ranges,
        wavelengths_m=wavelengths,
        directions=u,
        effective_directions=u_eff,
        phase_centre_m=np.array(centre, dtype=np.float64),
        power=np.array(det.power[: ok.size][ok], dtype=np.float64),
        snr_db=np.array(det.snr_db[: ok.size][ok], dtype=np.float64),
        fit_loss=loss[ok],
        group_ranges_m=np.stack(group_ranges),
        rotation_arms_m=arms,
    )


def _channel_apertures(
    array: ArrayGeometry, transmitter_correction: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(n_virtual, 3) transmitter and receiver position of each channel [m]; without
    ``transmitter_correction``, every transmitter at the origin and the receivers at the
    virtual positions (the model of :meth:`~radar_odom.array.ArrayGeometry.from_virtual`)."""
    if transmitter_correction:
        return array.channel_tx_positions_m, array.channel_rx_positions_m
    return np.zeros((array.n_virtual, 3)), array.element_positions_m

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
        radar = frame.radar
        u0, u1 = cfg.groups(radar.n_chirps)
        sep = u1 - u0
        dt = radar.pri_s * sep
        t_mid = frame.start_time_s + radar.pri_s * (u0 + u1 + cfg.group_length - 1) / 2
        self.last_cells = None
        # A linear array observes the velocity in the plane of its axis and the boresight and
        # the rotation about that plane's normal: the fits run in those components (basis_v,
        # basis_w; None for a planar array, whose fits are the full 3-D ones).
        plane = linear_array_plane(frame.array) if frame.array.aperture_rank == 1 else None
        if plane is not None and (cfg.solver == "pattern-search" or cfg.rotation == "kabsch"):
            raise ConfigError(
                "YuanEstimator: a linear array is estimated with solver='fast' and rotation='direction-rates'; got "
                f"solver={cfg.solver!r}, rotation={cfg.rotation!r}"
            )
        basis_v = None if plane is None else plane.basis
        normal = None if plane is None else plane.normal

        clock = _Stopwatch()
        # 0-4. Cells: dead channels left out, range-Doppler spectra of both groups (Eq. 13),
        # CA-CFAR on the reference channel at u0 (one synthetic target per cell), sub-bin range
        # and Doppler, angles at u0 and u1 (Eq. 22-24), geometry referred to the origin.
        try:
            cells = _measure_cells(frame, cfg.cells, (u0, u1), cfg.group_length, clock, allow_linear=True)
        except CellExtractionError as exc:
            return EgoMotion.invalid(t_mid, exc.n_detections, str(exc), self.name)
        m, n = cells.range_bins, cells.doppler_bins
        rb0, rb1 = cells.group_ranges_m[0], cells.group_ranges_m[-1]  # from the origin [m]
        z0, z1 = cells.values[0], cells.values[-1]
        dirs0, dirs1 = cells.group_directions[0], cells.group_directions[-1]
        coarse, ranges, wavelengths = cells.coarse_mps, cells.ranges_m, cells.wavelengths_m
        arms, u, u_eff = cells.rotation_arms_m, cells.directions, cells.effective_directions
        rng = np.random.default_rng(cfg.seed)

        try:
            # 6a. Coarse velocity from the Doppler bins: fixes the integer cycles.
            a_all = _observed(u_eff, basis_v)
            # Its inlier threshold: coarse_threshold_mps, at most coarse_threshold_bins of the
            # detection group's Doppler bin (a long group's finer bins give finer values, and
            # a loose threshold lets a wrong velocity along a weakly observed direction win).
            detect_length = u1 + cfg.group_length - u0 if cfg.span_detection else cfg.group_length
            coarse_threshold = min(cfg.coarse_threshold_mps, cfg.coarse_threshold_bins * radar.velocity_resolution_mps(detect_length))
            coarse_fit = self._fit(a_all[:, None, :], coarse[:, None], rng, a_all.shape[1], 1.0, coarse_threshold)
            coarse_v = _lift(coarse_fit.x, basis_v)
            # 6b. Phase differences (Eq. 25), ambiguity resolved, fine velocity (Eq. 26-27).
            phase = combined_phase_difference(z0, z1)
            reference = u_eff @ coarse_v if cfg.ambiguity == "fit" else coarse
            fine = resolve_ambiguity(phase, reference, radar, sep, wavelengths)
            # A cell's own Doppler must agree with its fine value: otherwise it is a moving
            # target whose velocity happens to alias onto the static pattern (or a bad cell).
            doppler_gate = min(cfg.doppler_gate_mps, cfg.doppler_gate_bins * radar.velocity_resolution_mps(detect_length))
            own = np.abs(fine - coarse) <= doppler_gate
            # A linear array's cell off its plane by more than half an ambiguity period gets the
            # wrong cycles from the in-plane coarse velocity and fails this gate: most cells
            # failing it is the plane assumption failing (docs/linear_arrays.md).
            n_measured = None if plane is None else len(cells)
            if n_measured is not None and (why := _off_plane_share(
                int(np.count_nonzero(own)), n_measured, "agree with their own Doppler", cfg
            )):
                raise EstimationError(why)
            if np.count_nonzero(own) < cfg.min_detections:
                raise EstimationError(f"{np.count_nonzero(own)} cells agree with their own Doppler")
            keep = np.flatnonzero(own)
            u, u_eff, dirs0, dirs1, phase = u[keep], u_eff[keep], dirs0[keep], dirs1[keep], phase[keep]
            fine, coarse, wavelengths, z0, z1 = fine[keep], coarse[keep], wavelengths[keep], z0[keep], z1[keep]
            rb0, rb1, ranges, m, n = rb0[keep], rb1[keep], ranges[keep], m[keep], n[keep]
            arms = arms[keep]
            weights = self._cell_weights(cells.snr_db[keep], z0.shape[1], radar, sep, wavelengths)
            # Only a rotation the frame claims (checked, see _claims_rotation) corrects the
            # velocity by b . omega (about u . (omega x p_c) / 2); an unclaimed one corrects nothing.
            omega_corr = np.zeros(3)
            for n_pass in range(2):  # translation and rotation, each corrected with the other
                vfit, fine = self._phase_velocity(phase, fine, u_eff, arms, omega_corr, radar, sep,
                                                  wavelengths, weights, rng, basis_v, n_measured)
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
                # 5. Rotation.
                omega, omega_cov, omega_v, rot_inliers = self._rotation(
                    dirs0, dirs1, rb0, rb1, velocity, omega_corr, dt, rng, vfit.inliers, normal,
                )
                clock.lap("rotation")
                ov = _observed(omega_v, basis_v)
                claimed, claim_reason = self._claims_rotation(
                    omega, omega_cov + ov @ vfit.covariance @ ov.T, rot_inliers, normal is not None
                )
                applied = omega_corr
                omega_corr = omega if claimed else np.zeros(3)
            if not claimed and np.any(applied != 0):  # the correction used is no longer claimed
                vfit, fine = self._phase_velocity(phase, fine, u_eff, arms, np.zeros(3), radar, sep,
                                                  wavelengths, weights, rng, basis_v, n_measured)
                velocity = _lift(vfit.x, basis_v)
                if cfg.solver == "pattern-search":
                    velocity, _ = pattern_search_velocity(ratios, u_eff, radar, sep, coarse_fit.x, None, wavelengths)
            # 7a. Velocity covariance: the weighted fit's (never below its per-cell model), plus
            # the error common to all cells, plus the rotation term's uncertainty.
            v_cov, v_to_omega = self._velocity_covariance(vfit, _observed(u_eff, basis_v), arms, weights)
            # 6c. The phase-difference velocity must agree with the Doppler bins' (a frame-level
            # gate): in dense scenes a handful of cells can agree on a wrong velocity and claim
            # millimetres per second. Then the frame's velocity is the Doppler one (and its
            # covariance), and the rotation is fitted again with it.
            velocity_source = "phase"
            v_inliers, v_sigma = vfit.inliers, vfit.sigma
            gap = velocity - coarse_v
            gap_obs = gap if basis_v is None else gap @ basis_v  # in the fitted components
            fit_cov = vfit.covariance  # the fit's own (the gate and the window choice use it)
            gap_m2 = float(gap_obs @ np.linalg.solve(coarse_fit.covariance + fit_cov, gap_obs))
            if (
                cfg.max_doppler_disagreement is not None
                and gap_m2 > cfg.max_doppler_disagreement
                and float(np.linalg.norm(gap)) > cfg.doppler_disagreement_floor_mps
            ):
                velocity_source = "doppler"
                velocity, v_sigma, fit_cov = coarse_v, coarse_fit.sigma, coarse_fit.covariance
                v_cov = self._doppler_covariance(coarse_fit, a_all)
                v_to_omega = np.zeros((a_all.shape[1], 3))
                v_inliers = coarse_fit.inliers[keep]
                if np.count_nonzero(v_inliers) < cfg.min_inliers:
                    raise EstimationError(
                        f"the phase velocity disagrees with the Doppler bins (squared distance {gap_m2:.0f}) "
                        f"and only {np.count_nonzero(v_inliers)} cells back the Doppler one"
                    )
                omega, omega_cov, omega_v, rot_inliers = self._rotation(
                    dirs0, dirs1, rb0, rb1, velocity, np.zeros(3), dt, rng, v_inliers, normal,
                )
                ov = _observed(omega_v, basis_v)
                claimed, claim_reason = self._claims_rotation(
                    omega, omega_cov + ov @ v_cov @ ov.T, rot_inliers, normal is not None
                )
            # 6d. A linear array's plane assumption, tested on the frame's own data: the phase
            # fit's residuals against the cells' noise model, and the share of cells it keeps.
            plane_check = None
            if plane is not None:
                plane_check = self._plane_check(vfit, a_all[keep], weights, len(cells))
                if plane_check.reason is not None:
                    raise EstimationError(plane_check.reason)
        except EstimationError as exc:
            return EgoMotion.invalid(t_mid, int(m.size), str(exc), self.name)

        # 7b. Joint covariance. The velocity error dv and the rotation error dw are coupled:
        # dv = dv_fit + J dw (the rotation term removed from every cell, J = v_to_omega) and
        # dw = dw_fit + S dv (the direction rates depend on v, S = omega_v), so
        # [[I, -J], [-S, I]] [dv; dw] = [dv_fit; dw_fit] with independent right-hand sides.
        # A frame that claims no rotation reports 0 and UNOBSERVED_VARIANCE, and its velocity
        # carries the uncorrected rotation term of a rate of rate_prior_std_radps.
        cov = np.zeros((6, 6))
        if plane is not None:
            # The plane assumption's error, for the fit whose velocity the frame reports.
            fitted, rows, w = (vfit, a_all[keep], weights) if velocity_source == "phase" else (coarse_fit, a_all, None)
            v_cov = v_cov + self._plane_assumption_covariance(fitted, rows, w, velocity, plane)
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
        self.last_cells = CellMeasurements(
            m, n, ranges, dirs0, dirs1, coarse, fine, v_inliers, rot_inliers
        )
        diagnostics = {
            "aperture": "planar" if plane is None else "linear",
            "velocity_inliers": int(np.count_nonzero(v_inliers)),
            "rotation_inliers": int(np.count_nonzero(rot_inliers)),
            "velocity_sigma_mps": v_sigma,
            "velocity_source": velocity_source,
            "rotation_observed": claimed,
            "rotation_claimed": claimed,
            "rotation_claim": claim_reason,
            "doppler_disagreement": gap_m2,
            "doppler_gap_mps": float(np.linalg.norm(gap)),
            "fit_velocity_covariance": fit_cov,
            "groups": (u0, u1),
            "stage_seconds": clock.seconds,
            "window": cfg.window,
        }
        if plane_check is not None:
            diagnostics["plane_check"] = plane_check
        return EgoMotion(t_mid, velocity, omega, cov, int(m.size), True, self.name, diagnostics)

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
        wavelengths: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Relative weight of each cell's phase-difference ``u . v``, in (0, 1], (k,).

        Thermal part: the phase of ``sum_p Z_p(u1) conj(Z_p(u0))`` over n channels at a
        per-channel SNR has variance ``1 / (n SNR)`` [rad^2], times (period / 2 pi)^2 in
        (m/s)^2 (Eq. 26); plus the per-cell model error ``cell_floor_mps``; the weight is
        ``floor^2 / (thermal + floor^2)`` (the fit's residuals set the overall scale).
        """
        period = ambiguity_period_mps(radar, sep, wavelengths)
        snr = 10 ** (np.asarray(snr_db, dtype=np.float64) / 10)
        thermal = (period / (2 * np.pi)) ** 2 / (n_channels * np.maximum(snr, 1.0))
        return self.config.cell_floor_mps**2 / (thermal + self.config.cell_floor_mps**2)

    def _phase_velocity(
        self, phase: NDArray[np.float64], fine: NDArray[np.float64],
        u_eff: NDArray[np.float64], arms: NDArray[np.float64], omega: NDArray[np.float64],
        radar: RadarConfig, sep: int, wavelengths: NDArray[np.float64], weights: NDArray[np.float64],
        rng: np.random.Generator, basis: NDArray[np.float64] | None = None, n_measured: int | None = None,
    ) -> tuple[RobustFit, NDArray[np.float64]]:
        """Weighted robust fit of v to the cells' ``u . v`` with the rotation term of ``omega``
        removed (Eq. 26-27), the cycles re-resolved with a first fit; (fit, fine values). With
        ``basis`` (3, m) the fit is of the m components ``v = basis x`` (a linear array's plane);
        with ``n_measured`` (a linear array's cells with valid angles) the fit must keep at least
        ``plane_min_inlier_fraction`` of them (see :meth:`_plane_check`)."""
        cfg = self.config
        offset = arms @ omega  # b . omega
        a = _observed(u_eff, basis)
        p = a.shape[1]
        vfit = self._fit(a[:, None, :], (fine - offset)[:, None], rng, p, 1.0, cfg.fine_threshold_mps, 64, weights)
        if cfg.ambiguity == "fit":  # re-resolve the cycles with the fine fit
            fine = resolve_ambiguity(phase, a @ vfit.x + offset, radar, sep, wavelengths)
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
        return vfit, fine

    def _velocity_covariance(
        self, vfit: RobustFit, u_eff: NDArray[np.float64], arms: NDArray[np.float64],
        weights: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Velocity covariance of the weighted phase fit and ``J = dv / d omega`` of its rotation term.

        ``sigma^2 (A^T W A)^-1`` with W the cells' relative weights (:meth:`_cell_weights`) and
        sigma^2 the inliers' weighted residual variance raised to its upper 95 % confidence
        bound from ``n - 3`` degrees of freedom (a few cells can show a small scatter by
        chance, and the inlier cut trims the tails), plus ``common_error^2 G 1 1^T G^T``
        (G = (A^T W A)^-1 A^T W over the inliers). The rotation term removed from cell k is
        ``b_k . omega`` (about ``omega . (p_c x u_k) / 2``), so ``J = -G B`` with rows ``B_k = b_k``.
        """
        from scipy.stats import chi2

        inl = vfit.inliers
        a, w = u_eff[inl], weights[inl]
        info_inv = np.linalg.inv(vfit.normal_matrix)
        gain = info_inv @ (a * w[:, None]).T  # (p, n) G
        dof = max(a.shape[0] - a.shape[1], 1)
        cov = vfit.covariance * _scale_factor(dof, self.config.covariance_scale_quantile)
        common = gain @ np.ones(a.shape[0])
        cov = cov + self.config.common_error_mps**2 * np.outer(common, common)
        return cov, -gain @ arms[inl]

    def _doppler_covariance(self, fit: RobustFit, u_eff: NDArray[np.float64]) -> NDArray[np.float64]:
        """Covariance of the Doppler-bin velocity: the fit's, raised to its upper 95 % bound as
        in :meth:`_velocity_covariance`, plus ``doppler_bias^2 n (A^T A)^-1`` over the n
        inliers: the sub-bin bias depends on where each peak falls in its bin, the same for
        every cell of similar Doppler, so it does not average out over cells (it is counted
        as if the n cells were one)."""
        from scipy.stats import chi2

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
    as the planar case's 7b; an unclaimed one is 0. The velocity normal to the plane and the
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


def _beam_fit(
    z: NDArray[np.complexfloating], directions: NDArray[np.float64], array: ArrayGeometry, radar: RadarConfig
) -> NDArray[np.float64]:
    """Share of each cell's energy that one plane wave from its direction explains, (k,)."""
    y = steering_vectors(np.nan_to_num(directions), array, radar.wavelength_m)
    num = np.abs(np.sum(z * np.conj(y), axis=1)) ** 2
    den = np.sum(np.abs(z) ** 2, axis=1) * z.shape[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, 0.0)


def _drop_dead_channels(
    cube: NDArray[np.complexfloating], array: ArrayGeometry
) -> tuple[NDArray[np.complexfloating], ArrayGeometry | None]:
    """Remove channels with (almost) no power; None when fewer than 3 remain."""
    sample = cube[:, :: max(1, cube.shape[1] // 4), ::4]
    power = np.mean(sample.real**2 + sample.imag**2, axis=(1, 2))
    power = np.where(np.isfinite(power), power, np.inf)  # non-finite channels are caught later
    live = power > _DEAD_CHANNEL_POWER * np.median(power)
    if np.all(live):
        return cube, array
    if np.count_nonzero(live) < 3:
        return cube, None
    return cube[live], array.subset(live)


_SAFE_PEAK_RANGE = (2.0**-30, 2.0**30)
"""A cube whose largest |Re|, |Im| lies in this range is used as it is; outside, it is scaled
by a power of two to a peak in [0.5, 1). Range-Doppler gains (up to n_samples * n_chirps) and
powers then stay far inside float32 (1e-38 to 3e38)."""


def _conditioned_samples(cube: NDArray[np.complexfloating]) -> NDArray[np.complexfloating]:
    """The cube, checked finite and, when far from unit scale, scaled by a power of two.

    Every estimator is invariant to the cube's scale; a power-of-two factor changes no
    mantissa, so the estimate is that of the unscaled cube.

    Raises
    ------
    CellExtractionError
        If any sample is NaN or infinite (the frame is invalid), or all samples are zero.
    """
    data = np.asarray(cube)
    peak = max(float(np.max(np.abs(data.real))), float(np.max(np.abs(data.imag)))) if data.size else 0.0
    if not np.isfinite(peak):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise CellExtractionError(
            f"non-finite samples: {bad} of {data.size} samples are NaN or infinite (all samples must be finite)", 0
        )
    if peak == 0.0:
        raise CellExtractionError("all samples are zero: no signal", 0)
    if _SAFE_PEAK_RANGE[0] <= peak <= _SAFE_PEAK_RANGE[1]:
        return data
    _, exponent = np.frexp(peak)
    return data * data.real.dtype.type(np.ldexp(1.0, -int(exponent)))


def _rescale_directions(
    directions: NDArray[np.float64], factor: NDArray[np.float64], array: ArrayGeometry
) -> NDArray[np.float64]:
    """Directions fitted with the centre wavelength, corrected to each cell's own.

    The phases constrain the components of u along the array's extent, and they scale with
    the carrier: those components are multiplied by ``factor`` (f_centre / f_cell); the
    component normal to a planar array follows from |u| = 1, keeping its sign.
    """
    pos = array.element_positions_m - array.element_positions_m.mean(axis=0)
    _, sv, vt = np.linalg.svd(pos, full_matrices=False) if pos.shape[0] >= 3 else (None, np.zeros(3), np.eye(3))
    span = vt[sv > 1e-6 * max(sv.max(), 1e-12)] if sv.size else np.zeros((0, 3))
    inplane = (directions @ span.T) @ span
    normal = directions - inplane
    inplane = inplane * factor[:, None]
    norm_normal = np.linalg.norm(normal, axis=1, keepdims=True)
    want = np.sqrt(np.clip(1 - np.sum(inplane**2, axis=1, keepdims=True), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = np.where(norm_normal > 0, normal * want / norm_normal, normal)
    out = inplane + normal
    return out / np.linalg.norm(out, axis=1, keepdims=True)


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
        "carrier_correction": False,
        "sidelobe_margin_db": None,
        "max_fit_loss": None,
        "doppler_gate_mps": float("inf"),
        "doppler_gate_bins": float("inf"),
        "max_doppler_disagreement": None,
        "max_rate_radps": None,
    }

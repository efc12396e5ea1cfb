"""Settings of the proposed estimator (:class:`YuanConfig`), shared by ``yuan`` and ``modified-doa``.

The modified-DOA baseline measures the proposed estimator's cells in its chirp groups, so its
configuration holds a :class:`YuanConfig`; keeping the class in this module lets both
estimators import it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from radar_odom.dsp.angles import AngleConfig
from radar_odom.dsp.cfar import CfarConfig
from radar_odom.egomotion.cells import CellConfig
from radar_odom.errors import ConfigError

__all__ = ["YuanConfig"]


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
    line_of_sight_compensation: bool = True
    """With ``span_detection``: the long group's values with each cell's quadratic slow-time
    phase removed (see :attr:`CellConfig.line_of_sight_compensation`)."""
    range_migration_compensation: bool = True
    """With ``span_detection``: every group's values with each cell's range-migration amplitude
    made even about the group's centre (see :attr:`CellConfig.range_migration_compensation`)."""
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
    ``doppler_gate_bins`` of the detection group's Doppler bin, though never less than
    ``doppler_bias_mps``."""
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
    leakage_weighting: bool = False
    """Add to each cell's variance that of the leakage it receives from every other detection
    (:attr:`~radar_odom.egomotion.cells.DetectedCells.leakage_mps`, docs/method.md Eq. (M76)):
    a cell beside a strong scatterer of another Doppler carries that scatterer's tone in its
    values. Off by default: on the full main job (at c0a4bfd, before the channels were
    combined with equal weights in Eq. (M35)) it lowered ``sequence_105``'s velocity NEES
    (5.6 -> 3.7) but raised ``scene1``'s vx APE above Kellner's (0.030 -> 0.042 m/s) and
    ``scene2``'s NEES (4.4 -> 7.0); see docs/method.md section 4.14."""
    rate_weighting: bool = True
    """Weight the cells' ``u . v`` by a variance that grows with the square of each cell's
    direction rate ``|v_perp| / R`` (its scatterers cross the beam during the chirp groups;
    near cells seen side-on carry errors several times the far ones'); the growth is
    estimated on each frame from the phase fit's own residuals (profile likelihood,
    :func:`~radar_odom.egomotion.yuan.direction_rate_variance_ratio`, docs/method.md
    section 4.14); planar arrays and the fast solver only. False: the thermal-plus-floor weights alone."""
    rate_error_shared: bool = True
    """The direction-rate part of the cells' errors (``rate_weighting``) is taken as shared by
    the cells of a frame (same sign: the cells of one near object sweep the same way), so it
    also enters the velocity covariance as one fully correlated term (docs/method.md, Eq. (M73));
    False: as independent per cell only."""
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
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"YuanConfig.{name} must be a positive integer, got {value!r}")
        for name in (
            "phase_centre_correction", "transmitter_correction", "carrier_correction", "time_alignment",
            "span_detection", "line_of_sight_compensation", "range_migration_compensation", "robust",
            "rate_weighting", "rate_error_shared", "leakage_weighting",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"YuanConfig.{name} must be True or False, got {getattr(self, name)!r}")
        for name in ("coarse_threshold_mps", "fine_threshold_mps", "doppler_gate_mps", "coarse_threshold_bins",
                     "doppler_gate_bins"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ConfigError(
                    f"YuanConfig.{name} must be a positive number (inf: no limit), got {value!r}"
                )
        if isinstance(self.first_group, bool) or not isinstance(self.first_group, int) or self.first_group < 0:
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
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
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
        """The detection and per-cell measurement settings of the cell steps 0-4 (see :func:`~radar_odom.egomotion.cells.measure_cells`);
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
            line_of_sight_compensation=self.line_of_sight_compensation,
            range_migration_compensation=self.range_migration_compensation,
            leakage=self.leakage_weighting,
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

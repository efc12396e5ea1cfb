"""Radar point clouds: one point per detection, with range, angles, radial velocity, power and SNR.

The baselines (Kellner, NDT) work on point clouds. From a raw frame the cloud is made as the
paper's Fig. 9 flow: range-Doppler FFT, CFAR, angle estimation per cell, range and radial
velocity from the cell's bin with sub-bin interpolation. These are the proposed estimator's
own detection and cell steps (:func:`~radar_odom.egomotion.cells.measure_cells`) run on one
chirp group, so every method sees the same detections. A user's own point cloud (range,
azimuth, elevation, radial velocity) enters through :meth:`PointCloud.from_arrays`.

**Decision (chirps)**: by default a frame's point cloud uses all its chirps as one group
(256 for Table I): its Doppler bin is ``lambda / (2 N T)`` = 0.38 m/s, four times finer than a
64-chirp group (1.52 m/s), and the range walk over the 5.1 ms of the frame (7 cm at 14 m/s)
stays within half a range bin. :class:`PointCloudConfig` selects any other group.

Sign convention: the radial velocity is the range rate, positive when the range grows; a
static scatterer in direction u has ``v_r = -u . v`` for a radar velocity v (radar frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.egomotion.base import EgoMotion, partial_ego_motion
from radar_odom.egomotion.cells import CellConfig, measure_cells
from radar_odom.egomotion.robust import RansacConfig, ransac_doppler_fit
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.frame import Frame

__all__ = ["PointCloud", "PointCloudConfig", "point_cloud_from_frame", "fit_point_cloud"]

_ANGLE_SLACK_RAD = 1e-9
"""Rounding allowed beyond [-pi, pi] (azimuth) and [-pi/2, pi/2] (elevation)."""


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Detections of one scan in the radar frame (x boresight, y left, z up).

    All per-point arrays have the same length k (``len(cloud)``) and are stored read-only
    copies. Build one from your own arrays with :meth:`from_arrays`, from a raw frame with
    :func:`point_cloud_from_frame`.

    Raises
    ------
    DataFormatError
        If the arrays are not 1-D of one length, range, angles or radial velocity are not
        finite, ranges are negative, angles are out of range, ``time_s`` is not finite or
        ``velocity_resolution_mps`` is not positive.
    """

    range_m: NDArray[np.float64]
    """(k,) range [m], non-negative."""
    azimuth_rad: NDArray[np.float64]
    """(k,) azimuth theta in the x-y plane from boresight towards +y [rad], in [-pi, pi]."""
    elevation_rad: NDArray[np.float64]
    """(k,) elevation phi from the x-y plane towards +z [rad], in [-pi/2, pi/2]."""
    radial_velocity_mps: NDArray[np.float64]
    """(k,) range rate [m/s], positive when the range grows (``-u . v`` for a static point)."""
    power: NDArray[np.float64]
    """(k,) detection power (|Z|^2 of the cell on the reference channel, linear); NaN when unknown."""
    snr_db: NDArray[np.float64]
    """(k,) CFAR signal-to-noise ratio [dB]; NaN when unknown."""
    time_s: float = 0.0
    """Time the scan refers to [s] (the centre of the chirps used)."""
    velocity_resolution_mps: float | None = None
    """Doppler bin of the chirps used, ``lambda / (2 N T)`` [m/s]; None when unknown."""

    def __post_init__(self) -> None:
        arrays = {}
        k = None
        for name in ("range_m", "azimuth_rad", "elevation_rad", "radial_velocity_mps", "power", "snr_db"):
            raw = getattr(self, name)
            try:
                arr = np.array(raw, dtype=np.float64)
            except (TypeError, ValueError):
                raise DataFormatError(
                    f"PointCloud.{name} must be real numbers, got {type(raw).__name__}"
                ) from None
            if arr.ndim != 1:
                raise DataFormatError(f"PointCloud.{name} must have shape (k,), got {arr.shape}")
            if k is None:
                k = arr.shape[0]
            elif arr.shape != (k,):
                raise DataFormatError(f"PointCloud.{name} must have shape ({k},) as range_m, got {arr.shape}")
            arrays[name] = arr
        for name in ("range_m", "azimuth_rad", "elevation_rad", "radial_velocity_mps"):
            bad = int(np.count_nonzero(~np.isfinite(arrays[name])))
            if bad:
                raise DataFormatError(f"PointCloud.{name} must be finite, got {bad} NaN or infinite values")
        checks = (
            ("range_m", 0.0, math.inf, "non-negative"),
            ("azimuth_rad", -math.pi - _ANGLE_SLACK_RAD, math.pi + _ANGLE_SLACK_RAD, "in [-pi, pi]"),
            (
                "elevation_rad",
                -math.pi / 2 - _ANGLE_SLACK_RAD,
                math.pi / 2 + _ANGLE_SLACK_RAD,
                "in [-pi/2, pi/2]",
            ),
        )
        for name, lo, hi, text in checks:
            arr = arrays[name]
            outside = (arr < lo) | (arr > hi)
            if np.any(outside):
                raise DataFormatError(
                    f"PointCloud.{name} must be {text}, got {int(np.count_nonzero(outside))} values outside "
                    f"(e.g. {arr[outside][0]!r}); angles are in radians"
                )
        for name, arr in arrays.items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if (
            isinstance(self.time_s, bool)
            or not isinstance(self.time_s, (int, float, np.number))
            or not math.isfinite(float(self.time_s))
        ):
            raise DataFormatError(f"PointCloud.time_s must be finite, got {self.time_s!r}")
        object.__setattr__(self, "time_s", float(self.time_s))
        res = self.velocity_resolution_mps
        if res is not None:
            if (
                isinstance(res, bool)
                or not isinstance(res, (int, float, np.floating))
                or not (math.isfinite(res) and res > 0)
            ):
                raise DataFormatError(
                    f"PointCloud.velocity_resolution_mps must be positive and finite or None, got {res!r}"
                )
            object.__setattr__(self, "velocity_resolution_mps", float(res))

    @classmethod
    def from_arrays(
        cls,
        range_m: ArrayLike,
        azimuth_rad: ArrayLike,
        radial_velocity_mps: ArrayLike,
        elevation_rad: ArrayLike | None = None,
        power: ArrayLike | None = None,
        snr_db: ArrayLike | None = None,
        time_s: float = 0.0,
        velocity_resolution_mps: float | None = None,
    ) -> "PointCloud":
        """A point cloud from a user's own detections (the inputs are copied, not modified).

        Parameters
        ----------
        range_m, azimuth_rad, radial_velocity_mps : (k,) array
            Range [m], azimuth [rad] and range rate [m/s] (positive receding).
        elevation_rad : (k,) array, optional
            Elevation [rad]; zeros for a planar radar.
        power, snr_db : (k,) array, optional
            Detection power (linear) and SNR [dB]; NaN when not given.
        time_s : float
            Time of the scan [s].
        velocity_resolution_mps : float, optional
            Doppler bin of the radar [m/s]; the Kellner estimator derives its default inlier
            threshold from it (else give the threshold explicitly).

        Raises
        ------
        DataFormatError
            Arrays that are not 1-D of one length, not finite, negative ranges or angles out
            of range (degrees given as radians are caught when they exceed pi).

        Returns
        -------
        PointCloud
        """
        k = np.shape(range_m)[0] if np.ndim(range_m) == 1 else 0  # other shapes fail in validation

        def default(value: ArrayLike | None, fill: float) -> ArrayLike:
            return np.full(k, fill) if value is None else value

        return cls(
            range_m,
            azimuth_rad,
            default(elevation_rad, 0.0),
            radial_velocity_mps,
            default(power, np.nan),
            default(snr_db, np.nan),
            time_s,
            velocity_resolution_mps,
        )

    def __len__(self) -> int:
        return int(self.range_m.shape[0])

    @property
    def directions(self) -> NDArray[np.float64]:
        """(k, 3) unit vectors ``[cos th cos ph, sin th cos ph, sin ph]`` (Eq. 28)."""
        th, ph = self.azimuth_rad, self.elevation_rad
        return np.stack([np.cos(th) * np.cos(ph), np.sin(th) * np.cos(ph), np.sin(ph)], axis=-1)

    @property
    def positions_m(self) -> NDArray[np.float64]:
        """(k, 3) Cartesian positions ``R u`` in the radar frame [m] (Eq. 28)."""
        return self.directions * self.range_m[:, None]

    def subset(self, mask: ArrayLike) -> "PointCloud":
        """The points selected by a boolean mask, an index array or a slice, in the same order.

        Parameters
        ----------
        mask : (k,) bool array, int index array or slice
            Which points to keep.

        Returns
        -------
        PointCloud
            A new cloud with the same ``time_s`` and ``velocity_resolution_mps``.
        """
        sel = mask if isinstance(mask, slice) else np.asarray(mask)
        return PointCloud(
            self.range_m[sel],
            self.azimuth_rad[sel],
            self.elevation_rad[sel],
            self.radial_velocity_mps[sel],
            self.power[sel],
            self.snr_db[sel],
            self.time_s,
            self.velocity_resolution_mps,
        )


@dataclass(frozen=True)
class PointCloudConfig:
    """Settings of :func:`point_cloud_from_frame`.

    Raises
    ------
    ConfigError
        If ``cells`` is not a :class:`~radar_odom.egomotion.cells.CellConfig`, ``first_chirp``
        is negative or ``n_chirps`` is below 2.
    """

    cells: CellConfig = field(default_factory=lambda: CellConfig(min_detections=0))
    """Detection and angle settings: the proposed estimator's (:class:`~radar_odom.egomotion.cells.CellConfig`
    defaults: Hann window, CA-CFAR, beam-fit gate, free-phase angles, carrier correction),
    except ``min_detections = 0``: a cloud may be empty."""
    first_chirp: int = 0
    """First chirp of the group the cloud is made from."""
    n_chirps: int | None = None
    """Chirps in the group; None: all chirps from ``first_chirp`` to the end of the frame."""

    def __post_init__(self) -> None:
        if not isinstance(self.cells, CellConfig):
            raise ConfigError(f"PointCloudConfig.cells must be a CellConfig, got {type(self.cells).__name__}")
        if (
            isinstance(self.first_chirp, bool)
            or not isinstance(self.first_chirp, int)
            or self.first_chirp < 0
        ):
            raise ConfigError(
                f"PointCloudConfig.first_chirp must be a non-negative integer, got {self.first_chirp!r}"
            )
        n = self.n_chirps
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 2):
            raise ConfigError(f"PointCloudConfig.n_chirps must be an integer >= 2 or None, got {n!r}")

    def group(self, n_frame_chirps: int) -> tuple[int, int]:
        """(first chirp, chirps) of the group in a frame of ``n_frame_chirps``; raises if it does not fit.

        Parameters
        ----------
        n_frame_chirps : int
            Chirps per frame.

        Returns
        -------
        (int, int)
            ``(first_chirp, length)``, length ``n_chirps`` or, when None, the rest of the frame.

        Raises
        ------
        ConfigError
            If fewer than 2 chirps are left or the group runs past the frame.
        """
        length = n_frame_chirps - self.first_chirp if self.n_chirps is None else self.n_chirps
        if length < 2 or self.first_chirp + length > n_frame_chirps:
            raise ConfigError(
                f"PointCloudConfig: {length} chirps from chirp {self.first_chirp} do not fit in a frame of "
                f"{n_frame_chirps} chirps (at least 2 are needed)"
            )
        return self.first_chirp, length

    def with_group(self, first_chirp: int, n_chirps: int | None) -> "PointCloudConfig":
        """The same settings for another chirp group.

        Parameters
        ----------
        first_chirp : int
            First chirp of the group.
        n_chirps : int or None
            Chirps in the group; None: to the end of the frame.

        Returns
        -------
        PointCloudConfig
            A new config (``self`` is not changed); validated as on creation.
        """
        return replace(self, first_chirp=first_chirp, n_chirps=n_chirps)


def point_cloud_from_frame(frame: Frame, config: PointCloudConfig | None = None) -> PointCloud:
    """The point cloud of one chirp group of a raw frame (paper Fig. 9: FFT, CFAR, angles, Doppler bin).

    Parameters
    ----------
    frame : Frame
        Raw cube with its radar and array.
    config : PointCloudConfig, optional
        Detection settings and chirp group; default all chirps of the frame.

    Returns
    -------
    PointCloud
        One point per detected cell that passed the angle gates: range from the sub-bin range
        bin, azimuth and elevation of the cell's direction (Eq. 22-24), radial velocity from
        the sub-bin Doppler bin, CFAR power and SNR; ``time_s`` is the centre of the group and
        ``velocity_resolution_mps`` its Doppler bin. It may be empty.

    Raises
    ------
    CellExtractionError
        Fewer than 3 live channels or non-finite samples (an :class:`~radar_odom.errors.EstimationError`).
    ConfigError
        A group that does not fit in the frame, or ``config`` is not a :class:`PointCloudConfig`.
    DataFormatError
        ``frame`` is not a :class:`~radar_odom.frame.Frame`.
    """
    if not isinstance(frame, Frame):
        raise DataFormatError(f"point_cloud_from_frame: expected a Frame, got {type(frame).__name__}")
    config = PointCloudConfig() if config is None else config
    if not isinstance(config, PointCloudConfig):
        raise ConfigError(
            f"point_cloud_from_frame: config must be a PointCloudConfig, got {type(config).__name__}"
        )
    radar = frame.radar
    start, length = config.group(radar.n_chirps)
    cells = measure_cells(frame, config.cells, (start,), length)
    # The coarse Doppler is the summed channels' phase rate, a . v with a the cell's effective
    # direction through the real apertures (docs/method.md section 4.11), not the direction u
    # from the origin: for the 8 x 8 URA, whose two-way phase centre sits 4.8 mm from the
    # origin, u . v differs from it by about |v| 4.8 mm / R, a bias of 1 cm/s at 5 m and 10 m/s
    # that a Doppler fit cannot average out. The points take the direction of a (|a| = 1 to
    # second order in the aperture over the range) and its radial velocity.
    a = cells.effective_directions
    norm = np.linalg.norm(a, axis=1)
    u = a / norm[:, None]
    return PointCloud(
        range_m=cells.ranges_m,
        azimuth_rad=np.arctan2(u[:, 1], u[:, 0]),
        elevation_rad=np.arcsin(np.clip(u[:, 2], -1.0, 1.0)),
        radial_velocity_mps=-cells.coarse_mps / norm,  # coarse is a . v = -dR/dt
        power=cells.power,
        snr_db=cells.snr_db,
        time_s=frame.start_time_s + radar.pri_s * (start + (length - 1) / 2),
        velocity_resolution_mps=radar.velocity_resolution_mps(length),
    )


def _design(cloud: PointCloud, model: str) -> tuple[NDArray[np.float64], tuple[int, ...]]:
    """(k, p) design of the Doppler model and the velocity components it observes."""
    if model == "2d":
        th = cloud.azimuth_rad
        return np.stack([np.cos(th), np.sin(th)], axis=1), (0, 1)  # v_r = -(vx cos th + vy sin th)
    return cloud.directions, (0, 1, 2)  # v_r = -u . v


def fit_point_cloud(
    cloud: PointCloud, model: Literal["3d", "2d"], ransac: RansacConfig, min_points: int, method: str
) -> EgoMotion:
    """Kellner's fit of one point cloud: RANSAC on the Doppler profile, least squares on the inliers.

    Returns an invalid :class:`EgoMotion` (not an exception) when the cloud is too small or
    no consensus is found.

    Parameters
    ----------
    cloud : PointCloud
        k detections with azimuth, elevation [rad] and radial velocity [m/s].
    model : {"3d", "2d"}
        ``"3d"``: fit (vx, vy, vz) to ``v_r = -u . v``; ``"2d"``: Kellner's planar
        ``v_r = -(vx cos(theta) + vy sin(theta))``, fit (vx, vy).
    ransac : RansacConfig
        Confidence, iteration cap, inlier threshold and seed.
    min_points : int
        Fewer points in the cloud give an invalid result.
    method : str
        Name stored in the result's ``method``.

    Returns
    -------
    EgoMotion
        At ``cloud.time_s``: the fitted velocity [m/s] with its covariance; the angular
        velocity (and vz for ``"2d"``) 0 with variance :data:`UNOBSERVED_VARIANCE`.
        ``diagnostics`` holds the inlier count, RANSAC iterations and threshold [m/s].

    Raises
    ------
    DataFormatError
        If ``cloud`` is not a :class:`~radar_odom.egomotion.pointcloud.PointCloud`.
    ConfigError
        If the inlier threshold cannot be derived (no explicit threshold and no
        ``cloud.velocity_resolution_mps``).
    """
    if not isinstance(cloud, PointCloud):
        raise DataFormatError(f"expected a PointCloud, got {type(cloud).__name__}")
    if len(cloud) < min_points:
        return EgoMotion.invalid(
            cloud.time_s, len(cloud), f"{len(cloud)} points, fewer than {min_points}", method
        )
    threshold = ransac.threshold_mps(cloud.velocity_resolution_mps)
    a, observed = _design(cloud, model)
    rng = np.random.default_rng(ransac.seed)
    try:
        fit, iterations = ransac_doppler_fit(
            a, cloud.radial_velocity_mps, threshold, rng, ransac.confidence, ransac.iterations(a.shape[1])
        )
    except EstimationError as exc:
        return EgoMotion.invalid(cloud.time_s, len(cloud), str(exc), method)
    diagnostics = {
        "model": model,
        "inliers": int(np.count_nonzero(fit.inliers)),
        "ransac_iterations": iterations,
        "inlier_threshold_mps": threshold,
        "velocity_sigma_mps": fit.sigma,
    }
    return partial_ego_motion(cloud.time_s, fit.x, fit.covariance, observed, len(cloud), method, diagnostics)

"""One scan's planar sensor velocity from its Doppler profile (Kellner's RANSAC fit), with its covariance.

Step 1 of the odometry on recorded detections (:mod:`radar_odom.planar_odometry`): each scan's
static world gives the sensor's planar velocity over ground by RANSAC on the Doppler profile
(Kellner et al. 2013; ``v_r = -u . v_s``) and least squares on the inliers, with its covariance
plus the errors common to the scan's detections (``model_error_mps``, and the fit's response to
an azimuth-scale error, ``azimuth_scale_std``), which do not average out over detections.
docs/real_recordings.md states the models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from radar_odom.datasets.base import Scan
from radar_odom.egomotion.robust import ransac_doppler_fit
from radar_odom.errors import ConfigError, DataFormatError, EstimationError

__all__ = ["ScanVelocity", "ScanVelocityConfig", "scan_velocity"]


def _positive(owner: str, name: str, value: object) -> None:
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{owner}.{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class ScanVelocityConfig:
    """How one scan's planar sensor velocity is fitted (:func:`scan_velocity`).

    Raises
    ------
    ConfigError
        If a threshold or count is not positive, or ``confidence`` is not in (0, 1).
    """

    inlier_threshold_mps: float = 0.15
    """Largest ``|v_r + u . v_s|`` of a static detection [m/s]: about twice the spread of the
    static detections about the Doppler model on RadarScenes (median 0.05-0.08 m/s)."""
    confidence: float = 0.999
    """RANSAC stops once an all-static pair has been drawn with this probability."""
    max_iterations: int = 60
    """Pairs drawn at most (confidence 0.999 down to 34 % static detections, 0.98 at 25 %)."""
    min_inliers: int = 6
    """A scan with fewer static detections is invalid."""
    model_error_mps: float = 0.03
    """Per-axis error of a scan's velocity shared by its detections [m/s], added to the fit's
    covariance (azimuth calibration, time stamp, the static world's own motion)."""
    azimuth_offset_std_rad: float = 0.0
    """Error of the scan's azimuths common to all its detections [rad] (mounting, calibration):
    it turns the fitted velocity, and its effect on the fit is added to the covariance."""
    azimuth_scale_std: float = 0.02
    """Relative error of the azimuths' scale common to the scan [1] (an azimuth error growing
    towards the edges of the field of view); its effect on the fit is added to the covariance.
    It moves a velocity along the boresight or across it in the magnitude, but a velocity some
    way off the boresight (RadarScenes' front radars, 25 deg) across its direction, which in
    the vehicle frame is the lateral speed that carries the yaw rate. 0.02 (1 deg at the field
    of view's edge, 50 deg): on RadarScenes sequence 105 it lowered the yaw rate's mean error
    and the twist's NEES (``evaluation/recording_odometry_variants.py``, docs/real_recordings.md)."""
    seed: int = 0
    """Seed of the RANSAC pairs, mixed with the scan's radar and time stamp, so that a scan's fit
    does not depend on which span of the recording is run."""

    def __post_init__(self) -> None:
        for name in ("inlier_threshold_mps", "model_error_mps"):
            _positive("ScanVelocityConfig", name, getattr(self, name))
        for name in ("azimuth_offset_std_rad", "azimuth_scale_std"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"ScanVelocityConfig.{name} must be a finite number >= 0, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"ScanVelocityConfig.seed must be a non-negative integer, got {self.seed!r}")
        if not (0 < self.confidence < 1):
            raise ConfigError(f"ScanVelocityConfig.confidence must be in (0, 1), got {self.confidence!r}")
        for name in ("max_iterations", "min_inliers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"ScanVelocityConfig.{name} must be a positive integer, got {value!r}")


@dataclass(frozen=True, eq=False)
class ScanVelocity:
    """One scan's planar velocity of its sensor over ground, in the sensor frame."""

    time_s: float
    sensor_id: int
    velocity_mps: NDArray[np.float64]
    """(2,) sensor velocity (x boresight, y left) [m/s]; zeros when invalid."""
    covariance: NDArray[np.float64]
    """(2, 2) [(m/s)^2]; 1e6 I when invalid."""
    n_inliers: int
    n_detections: int
    valid: bool
    reason: str = ""
    """Why the scan is invalid ("" when valid)."""
    static: NDArray[np.bool_] | None = None
    """(n_detections,) which of the scan's detections the fit took as static (None when invalid)."""


_INVALID_VARIANCE = 1e6


def scan_velocity(scan: Scan, config: ScanVelocityConfig | None = None) -> ScanVelocity:
    """The sensor's planar velocity from a scan's Doppler profile (Kellner's RANSAC fit).

    Parameters
    ----------
    scan : Scan
        Detections of one radar cycle (azimuth, radial velocity positive receding).
    config : ScanVelocityConfig, optional

    Returns
    -------
    ScanVelocity
        Invalid (with the reason) when the scan has too few finite detections, every pair is
        degenerate, or fewer than ``min_inliers`` detections agree.
    """
    cfg = config or ScanVelocityConfig()
    if not isinstance(scan, Scan):
        raise DataFormatError(f"scan_velocity: expected a Scan, got {type(scan).__name__}")
    az, vr = scan.azimuth_rad, scan.radial_velocity_mps
    ok = np.isfinite(az) & np.isfinite(vr)
    if scan.elevation_rad is not None:
        ok &= np.isfinite(scan.elevation_rad)
    n = int(ok.size)

    def invalid(reason: str, n_in: int = 0) -> ScanVelocity:
        return ScanVelocity(scan.time_s, scan.sensor_id, np.zeros(2), _INVALID_VARIANCE * np.eye(2), n_in, n, False, reason)

    if np.count_nonzero(ok) < cfg.min_inliers:
        return invalid(f"{np.count_nonzero(ok)} finite detections, fewer than {cfg.min_inliers}")
    a = np.column_stack([np.cos(az[ok]), np.sin(az[ok])])
    if scan.elevation_rad is not None:  # the planar velocity of a level radar: ground projection
        a = a * np.cos(scan.elevation_rad[ok])[:, None]
    rng = np.random.default_rng([cfg.seed, scan.sensor_id, int(round(scan.time_s * 1e6)) & 0xFFFFFFFFFFFF])
    try:
        fit, _ = ransac_doppler_fit(a, vr[ok], cfg.inlier_threshold_mps, rng, cfg.confidence, cfg.max_iterations)
    except EstimationError as exc:
        return invalid(str(exc))
    n_in = int(np.count_nonzero(fit.inliers))
    if n_in < cfg.min_inliers:
        return invalid(f"{n_in} static detections agree, fewer than {cfg.min_inliers}", n_in)
    cov = fit.covariance + cfg.model_error_mps**2 * np.eye(2)
    if cfg.azimuth_offset_std_rad or cfg.azimuth_scale_std:
        inl = fit.inliers
        az_in = az[ok][inl]
        a_in = a[inl]
        # d v_r / d az of each static detection at the fitted velocity (v_r = -a . v, a carrying
        # the elevation's cos(el) for a radar that measures elevation)
        slope = (a_in[:, 1] * fit.x[0] - a_in[:, 0] * fit.x[1])
        solve = np.linalg.solve(a_in.T @ a_in, a_in.T)
        s_off, s_scale = solve @ slope, solve @ (slope * az_in)
        cov = cov + cfg.azimuth_offset_std_rad**2 * np.outer(s_off, s_off)
        cov = cov + cfg.azimuth_scale_std**2 * np.outer(s_scale, s_scale)
    static = np.zeros(n, dtype=bool)
    static[np.flatnonzero(ok)[fit.inliers]] = True
    return ScanVelocity(scan.time_s, scan.sensor_id, np.asarray(fit.x, dtype=np.float64), cov, n_in, n, True, static=static)

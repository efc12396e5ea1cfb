"""Kellner's instantaneous ego-motion from one scan's Doppler profile (ITSC 2013), planar and 3-D.

For a static scatterer in direction u the radial velocity is ``v_r = -u . v`` (v the radar's
velocity in its own frame). Kellner et al. fit the planar version,
``v_r = -(vx cos(theta) + vy sin(theta))``, to the (azimuth, Doppler) profile of one scan:
RANSAC separates the static points from moving ones and clutter, then least squares on the
inliers gives the velocity. The 3-D extension uses the full direction (azimuth and
elevation) and fits (vx, vy, vz).

Doppler alone does not observe rotation: the estimates carry angular velocity 0 with a
variance of :data:`UNOBSERVED_VARIANCE` (and so does vz for the planar model), so that a
fusion back end can take them as they are.

References
----------
.. [1] D. Kellner, M. Barjenbruch, J. Klappstein, J. Dickmann, K. Dietmayer, "Instantaneous
   ego-motion estimation using Doppler radar", IEEE ITSC 2013, pp. 869-874.
.. [2] Yuan et al. 2023, Section IV (baselines); docs/method.md sections 5.2 and 9.6.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from radar_odom.egomotion.base import UNOBSERVED_VARIANCE, EgoMotion, build_config, partial_ego_motion, register_estimator
from radar_odom.egomotion.cells import CellExtractionError
# fit_point_cloud, RansacConfig, ransac_doppler_fit and partial_ego_motion were defined here
# before and stay importable from this module.
from radar_odom.egomotion.pointcloud import PointCloud, PointCloudConfig, fit_point_cloud, point_cloud_from_frame
from radar_odom.egomotion.robust import RansacConfig, ransac_doppler_fit
from radar_odom.errors import ConfigError
from radar_odom.frame import Frame

__all__ = [
    "UNOBSERVED_VARIANCE",
    "RansacConfig",
    "KellnerConfig",
    "KellnerEstimator",
    "KellnerPlanarEstimator",
    "ransac_doppler_fit",
    "fit_point_cloud",
    "partial_ego_motion",
]


@dataclass(frozen=True)
class KellnerConfig:
    """Settings of :class:`KellnerEstimator`.

    Raises
    ------
    ConfigError
        If ``model`` is unknown, a sub-config has the wrong type, or ``min_points < 3``.
    """

    model: Literal["3d", "2d"] = "3d"
    """``3d``: fit (vx, vy, vz) from azimuth and elevation; ``2d``: Kellner's planar model, fit
    (vx, vy) from azimuth only (vz is then unobserved)."""
    point_cloud: PointCloudConfig = field(default_factory=PointCloudConfig)
    """How a raw frame becomes a point cloud (default: all chirps of the frame as one group)."""
    ransac: RansacConfig = field(default_factory=RansacConfig)
    """RANSAC and inlier threshold."""
    min_points: int = 6
    """Fewer points in the cloud make the result invalid."""

    def __post_init__(self) -> None:
        if self.model not in ("3d", "2d"):
            raise ConfigError(f"KellnerConfig.model must be '3d' or '2d', got {self.model!r}")
        if not isinstance(self.point_cloud, PointCloudConfig) or not isinstance(self.ransac, RansacConfig):
            raise ConfigError(
                "KellnerConfig.point_cloud and .ransac must be a PointCloudConfig and a RansacConfig"
            )
        if isinstance(self.min_points, bool) or not isinstance(self.min_points, int) or self.min_points < 3:
            raise ConfigError(f"KellnerConfig.min_points must be an integer >= 3, got {self.min_points!r}")


@register_estimator("kellner")
class KellnerEstimator:
    """Kellner et al.'s Doppler-profile ego-motion, 3-D with elevation by default.

    The velocity comes from one scan's radial velocities alone, so the angular velocity is
    not observed: it is reported as 0 with variance :data:`UNOBSERVED_VARIANCE` (1e6 (rad/s)^2),
    as is vz for the planar model; ``valid`` stays True whenever the velocity is estimated.
    The velocity covariance comes from the residuals of the final least squares.

    Parameters
    ----------
    config : KellnerConfig, optional
        Settings; default :class:`KellnerConfig()` with ``model = DEFAULT_MODEL``.
    **options
        Fields of :class:`KellnerConfig`, as an alternative to ``config``.

    Raises
    ------
    ConfigError
        If both ``config`` and ``options`` are given or an option is invalid.

    References
    ----------
    .. [1] D. Kellner, M. Barjenbruch, J. Klappstein, J. Dickmann, K. Dietmayer, "Instantaneous
       ego-motion estimation using Doppler radar", IEEE ITSC 2013, pp. 869-874.
    """

    DEFAULT_MODEL: ClassVar[Literal["3d", "2d"]] = "3d"
    """Model when no config is given (the planar subclass overrides it)."""

    name: ClassVar[str]
    """Registered name (set by :func:`~radar_odom.egomotion.base.register_estimator`)."""

    def __init__(self, config: KellnerConfig | None = None, **options: Any) -> None:
        merged = {"model": self.DEFAULT_MODEL, **options} if config is None else options
        self.config = build_config(type(self).__name__, KellnerConfig, config, merged)

    def process_frame(self, frame: Frame) -> EgoMotion:
        """Point cloud of the frame (FFT, CFAR, angles, sub-bin Doppler), then :meth:`process_point_cloud`.

        Parameters
        ----------
        frame : Frame
            Raw cube with its radar and array.

        Returns
        -------
        EgoMotion
            As :meth:`process_point_cloud`; invalid (with the time of the group's centre)
            when no point cloud can be made.

        Raises
        ------
        DataFormatError
            If ``frame`` is not a :class:`~radar_odom.frame.Frame`.
        ConfigError
            If the configured chirp group does not fit in the frame.
        """
        try:
            cloud = point_cloud_from_frame(frame, self.config.point_cloud)
        except CellExtractionError as exc:
            start, length = self.config.point_cloud.group(frame.radar.n_chirps)
            t = frame.start_time_s + frame.radar.pri_s * (start + (length - 1) / 2)
            return EgoMotion.invalid(t, exc.n_detections, str(exc), self.name)
        return self.process_point_cloud(cloud)

    def process_point_cloud(self, cloud: PointCloud) -> EgoMotion:
        """Velocity from one point cloud (a user's own, or one from :func:`point_cloud_from_frame`).

        Parameters
        ----------
        cloud : PointCloud
            k detections; see :func:`fit_point_cloud`.

        Returns
        -------
        EgoMotion
            Velocity [m/s] (vz unobserved for the planar model), angular velocity unobserved;
            invalid when there are fewer than ``min_points`` points or no consensus.

        Raises
        ------
        DataFormatError
            If ``cloud`` is not a :class:`~radar_odom.egomotion.pointcloud.PointCloud`.
        ConfigError
            If the inlier threshold cannot be derived from the cloud.
        """
        cfg = self.config
        return fit_point_cloud(cloud, cfg.model, cfg.ransac, cfg.min_points, self.name)


@register_estimator("kellner-2d")
class KellnerPlanarEstimator(KellnerEstimator):
    """Kellner's original planar model: (vx, vy) from azimuth and Doppler; vz unobserved."""

    DEFAULT_MODEL = "2d"

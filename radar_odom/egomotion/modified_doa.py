"""Modified DOA: the proposed method's detections and angles, velocity from Doppler bins only.

The paper's first baseline (Section IV; docs/method.md section 5.3): the same chirp groups, CFAR
detections and per-cell angles as the proposed estimator (its cell steps 0-4, shared through
:func:`~radar_odom.egomotion.cells.measure_cells`), then a Kellner-style fit of the full 3-D
velocity to the cells' radial velocities from their sub-bin Doppler bins, ``v_r = -u . v``:
RANSAC, then least squares on the inliers. There is no phase-difference step, so its accuracy
is set by the Doppler bin of the detection group, not by the phase: with the proposed
estimator's default long-group detection (``YuanConfig.span_detection``) the 256 chirps the
two groups span (0.38 m/s bins on Table I), with ``proposed=YuanConfig(span_detection=False)``
the first group, as the paper's baseline (1.52 m/s for 64 chirps). The RANSAC threshold stays a
quarter of one short group's bin either way.

Doppler does not observe rotation: the angular velocity is 0 with variance
:data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from radar_odom.egomotion.base import EgoMotion, build_config, partial_ego_motion, register_estimator
from radar_odom.egomotion.cells import CellExtractionError, measure_cells
from radar_odom.egomotion.pointcloud import PointCloud, fit_point_cloud
from radar_odom.egomotion.robust import RansacConfig, ransac_doppler_fit
from radar_odom.egomotion.yuan_config import YuanConfig
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.frame import Frame

__all__ = ["ModifiedDoaConfig", "ModifiedDoaEstimator"]


@dataclass(frozen=True)
class ModifiedDoaConfig:
    """Settings of :class:`ModifiedDoaEstimator`.

    Raises
    ------
    ConfigError
        If ``proposed`` or ``ransac`` has the wrong type.
    """

    proposed: YuanConfig = field(default_factory=YuanConfig)
    """The proposed estimator's settings, of which the chirp groups (``group_length``,
    ``first_group``, ``separation``) and the detection and angle fields (:attr:`YuanConfig.cells`)
    are used: the same cells as ``yuan``."""
    ransac: RansacConfig = field(default_factory=RansacConfig)
    """RANSAC and inlier threshold of the Doppler fit (default a quarter of a group's Doppler
    bin, 0.38 m/s for 64 chirps)."""

    def __post_init__(self) -> None:
        if not isinstance(self.proposed, YuanConfig) or not isinstance(self.ransac, RansacConfig):
            raise ConfigError(
                "ModifiedDoaConfig.proposed and .ransac must be a YuanConfig and a RansacConfig, got "
                f"{type(self.proposed).__name__} and {type(self.ransac).__name__}"
            )


@register_estimator("modified-doa")
class ModifiedDoaEstimator:
    """3-D velocity from the proposed method's cells and their Doppler bins (no phase differences).

    The angular velocity is not observed: 0 with variance 1e6 (rad/s)^2; ``valid`` stays True
    whenever the velocity is estimated. The velocity covariance comes from the residuals of
    the final least squares.

    Parameters
    ----------
    config : ModifiedDoaConfig, optional
        Settings; default :class:`ModifiedDoaConfig()`.
    **options
        Fields of :class:`ModifiedDoaConfig`, as an alternative to ``config``.

    Raises
    ------
    ConfigError
        If both ``config`` and ``options`` are given or an option is invalid.
    """

    name: ClassVar[str]
    """Registered name (set by :func:`~radar_odom.egomotion.base.register_estimator`)."""

    def __init__(self, config: ModifiedDoaConfig | None = None, **options: Any) -> None:
        self.config = build_config("ModifiedDoaEstimator", ModifiedDoaConfig, config, options)

    def process_frame(self, frame: Frame) -> EgoMotion:
        """Estimate v over one frame; invalid (not an exception) when it cannot.

        Parameters
        ----------
        frame : Frame
            Raw cube with its radar and array.

        Returns
        -------
        EgoMotion
            (vx, vy, vz) [m/s] at the midpoint between the two groups' centres, fitted to
            ``v_r = -u . v`` over the cells' effective directions and sub-bin Doppler radial
            velocities (the detection group's, see the module notes); angular velocity 0 with variance
            :data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE`.

        Raises
        ------
        DataFormatError
            If ``frame`` is not a :class:`~radar_odom.frame.Frame`.
        ConfigError
            If the chirp groups of ``proposed`` do not fit in the frame.
        """
        if not isinstance(frame, Frame):
            raise DataFormatError(f"ModifiedDoaEstimator: expected a Frame, got {type(frame).__name__}")
        prop, radar = self.config.proposed, frame.radar
        u0, u1 = prop.groups(radar.n_chirps)
        t_mid = frame.start_time_s + radar.pri_s * (u0 + u1 + prop.group_length - 1) / 2
        # Steps 1-4 of the proposed method: spectra, CFAR at u0, sub-bin range and Doppler, angles.
        try:
            cells = measure_cells(frame, prop.cells, (u0, u1), prop.group_length)
        except CellExtractionError as exc:
            return EgoMotion.invalid(t_mid, exc.n_detections, str(exc), self.name)
        # Kellner-style fit of v_r = -u . v to the cells' Doppler-bin radial velocities.
        threshold = self.config.ransac.threshold_mps(radar.velocity_resolution_mps(prop.group_length))
        rng = np.random.default_rng(self.config.ransac.seed)
        try:
            fit, iterations = ransac_doppler_fit(
                cells.effective_directions,
                -cells.coarse_mps,
                threshold,
                rng,
                self.config.ransac.confidence,
                self.config.ransac.iterations(3),
            )
        except EstimationError as exc:
            return EgoMotion.invalid(t_mid, len(cells), str(exc), self.name)
        diagnostics = {
            "inliers": int(np.count_nonzero(fit.inliers)),
            "ransac_iterations": iterations,
            "inlier_threshold_mps": threshold,
            "velocity_sigma_mps": fit.sigma,
            "groups": (u0, u1),
        }
        return partial_ego_motion(t_mid, fit.x, fit.covariance, (0, 1, 2), len(cells), self.name, diagnostics)

    def process_point_cloud(self, cloud: PointCloud) -> EgoMotion:
        """For a point cloud (angles and Doppler already measured) the method is Kellner's 3-D fit.

        Parameters
        ----------
        cloud : PointCloud
            k detections with angles [rad] and radial velocity [m/s].

        Returns
        -------
        EgoMotion
            As :func:`~radar_odom.egomotion.pointcloud.fit_point_cloud` with the 3-D model and
            ``proposed.min_detections`` as the minimum number of points.

        Raises
        ------
        DataFormatError
            If ``cloud`` is not a :class:`~radar_odom.egomotion.pointcloud.PointCloud`.
        ConfigError
            If the inlier threshold cannot be derived from the cloud.
        """
        return fit_point_cloud(
            cloud, "3d", self.config.ransac, self.config.proposed.min_detections, self.name
        )

"""Fusion of per-update radar ego-motion into trajectories.

Back ends by name: ``dead-reckoning``, ``ekf``, ``gtsam-batch``, ``gtsam-isam2``,
``gtsam-imu``; one call: :func:`fuse`.
"""

from radar_odom.fusion.api import fuse, make_backend
from radar_odom.fusion.base import BACKENDS, FusionBackend, FusionConfig, RadarStep, make_steps, radar_to_body_twist
from radar_odom.fusion.imu import ImuMeasurements, ImuNoise, simulate_imu
from radar_odom.fusion.trajectory import Trajectory, pose_errors

__all__ = [
    "fuse",
    "make_backend",
    "BACKENDS",
    "FusionBackend",
    "FusionConfig",
    "RadarStep",
    "make_steps",
    "radar_to_body_twist",
    "ImuMeasurements",
    "ImuNoise",
    "simulate_imu",
    "Trajectory",
    "pose_errors",
]

"""Fusion of per-update radar ego-motion into trajectories.

Back ends by name: ``dead-reckoning``, ``ekf``, ``gtsam-batch``, ``gtsam-isam2``,
``gtsam-imu``, ``ekf-imu``; one call: :func:`fuse`; online use frame by frame:
:class:`radar_odom.odometry.RadarOdometry`.
"""

from radar_odom.fusion.api import MODES, backend_class, fuse, fuse_modes, make_backend, run_backend
from radar_odom.fusion.base import (
    BACKENDS,
    FusionBackend,
    FusionConfig,
    OnlineBounds,
    PoseEstimate,
    RadarStep,
    StepBuilder,
    VehicleDynamics,
    VehicleModel,
    make_steps,
    radar_to_body_twist,
)
from radar_odom.fusion.imu import ImuMeasurements, ImuNoise, simulate_imu
from radar_odom.fusion.trajectory import Trajectory, pose_errors

__all__ = [
    "MODES",
    "backend_class",
    "fuse",
    "fuse_modes",
    "make_backend",
    "run_backend",
    "OnlineBounds",
    "PoseEstimate",
    "StepBuilder",
    "VehicleDynamics",
    "VehicleModel",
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

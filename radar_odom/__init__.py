"""radar_odom: 3-D radar ego-motion and odometry from raw multi-channel FMCW data.

The package starts from the ADC samples of a multi-channel FMCW radar, estimates the
radar's velocity and angular velocity within one frame (Yuan et al., IEEE Trans. Radar
Systems 2023) and fuses the estimates into trajectories.
"""

from radar_odom.array import ArrayGeometry
from radar_odom.egomotion.base import EgoMotion, estimate, make_estimator
from radar_odom.errors import ConfigError, DataFormatError, EstimationError, RadarOdomError
from radar_odom.frame import Frame, Truth
from radar_odom.motion import ConstantTwistMotion, PiecewiseTwistTrajectory
from radar_odom.radar import SPEED_OF_LIGHT_MPS, RadarConfig
from radar_odom.scene import Scatterers, draw_case_a
from radar_odom.simulate import SimulationConfig, simulate_frame

__version__ = "0.1.0"

__all__ = [
    "ArrayGeometry",
    "ConfigError",
    "ConstantTwistMotion",
    "DataFormatError",
    "EgoMotion",
    "EstimationError",
    "Frame",
    "PiecewiseTwistTrajectory",
    "RadarConfig",
    "RadarOdomError",
    "SPEED_OF_LIGHT_MPS",
    "Scatterers",
    "SimulationConfig",
    "Truth",
    "draw_case_a",
    "estimate",
    "make_estimator",
    "simulate_frame",
]

"""Causal online radar odometry: frames in one at a time, the newest pose out.

:class:`RadarOdometry` is what a pipeline calls frame by frame (the shape of kiss-icp's
``KissICP.register_frame``): each call runs the ego-motion estimator on the frame, turns the
estimate into a body step (:class:`~radar_odom.fusion.base.StepBuilder`: priors, vehicle
model, extrinsics, invalid frames bridged from the past only), feeds it to an online fusion
back end and returns the newest pose with its covariance. Nothing it returns depends on a
later frame. With the default ``gtsam-isam2`` back end (and with ``gtsam-imu``) the smoother
keeps a fixed-lag window (``lag_s``), so the optimisation's memory and time per frame stay
bounded over any drive; the back end's record of every pose (for its ``trajectory()``, about
0.5 kB per frame) is what grows (``evaluation/bench_online.py`` measures it over 10 000 frames).

For a whole recording at once, smoothed, see :func:`radar_odom.fusion.fuse`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.egomotion.base import EgoMotion, Estimator, make_estimator
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.frame import Frame
from radar_odom.fusion.api import backend_class, make_backend, online_trajectory
from radar_odom.fusion.base import BACKENDS, FusionConfig, OnlineBounds, PoseEstimate, StepBuilder, as_pose
from radar_odom.fusion.trajectory import Trajectory

__all__ = ["OdometryUpdate", "RadarOdometry", "DEFAULT_LAG_S"]

DEFAULT_LAG_S = 2.0
"""Fixed-lag window of the online smoother [s] (about 100 frames of Table I)."""


@dataclass(frozen=True, eq=False)
class OdometryUpdate:
    """What one :meth:`RadarOdometry.register_frame` call returns."""

    pose: PoseEstimate
    """The newest body pose (at the end of this frame's step) with its covariance."""
    estimate: EgoMotion
    """The frame's radar ego-motion estimate (radar frame), valid or not."""

    @property
    def time_s(self) -> float:
        """Time of the pose [s]."""
        return self.pose.time_s


class RadarOdometry:
    """Online, causal odometry from radar frames (or from ego-motion estimates).

    Parameters
    ----------
    estimator : str or Estimator
        A registered estimator name (``"yuan"``, ``"kellner"``, ...) or an object with
        ``process_frame(frame) -> EgoMotion``.
    backend : str
        An online fusion back end (one whose ``modes`` include ``"online"``): ``gtsam-isam2``
        (default, fixed-lag), ``ekf``, ``dead-reckoning``, or one with an IMU.
    extrinsics : (4, 4) array, optional
        Radar pose in the body frame ``T_br``; identity when None.
    initial_pose : (4, 4) array, optional
        Body-to-world pose at the start; identity when None.
    config : FusionConfig, optional
        Motion prior (stated dynamics), vehicle model, priors; defaults when None.
    imu : ImuMeasurements, optional
        For back ends that need an IMU.
    lag_s : float, optional
        Window of the fixed-lag smoother for ``gtsam-isam2`` and ``gtsam-imu`` [s]; None keeps
        every pose (memory and time per frame grow with the drive).
    keep_history : bool
        Keep every returned pose for :meth:`trajectory` (about 0.4 kB per frame; the back end
        keeps its own record besides).

    Raises
    ------
    ConfigError
        If the estimator or back end is unknown, the back end has no online mode, or the IMU
        is missing for a back end that needs it.
    """

    def __init__(
        self,
        estimator: str | Estimator = "yuan",
        backend: str = "gtsam-isam2",
        *,
        extrinsics: ArrayLike | None = None,
        initial_pose: ArrayLike | None = None,
        config: FusionConfig | None = None,
        imu: Any | None = None,
        lag_s: float | None = DEFAULT_LAG_S,
        keep_history: bool = True,
    ) -> None:
        self.estimator = make_estimator(estimator) if isinstance(estimator, str) else estimator
        if not callable(getattr(self.estimator, "process_frame", None)):
            raise ConfigError(f"RadarOdometry: expected an estimator name or object with process_frame, got {estimator!r}")
        cls = backend_class(backend)
        if "online" not in cls.modes:
            online = ", ".join(sorted(n for n, c in BACKENDS.items() if "online" in c.modes))
            raise ConfigError(f"RadarOdometry: back end {backend!r} has no online mode; online back ends: {online}")
        self.config = config or FusionConfig()
        options: dict[str, Any] = {}
        if cls.needs_imu:
            if imu is None:
                raise ConfigError(f"RadarOdometry: back end {backend!r} expected imu=ImuMeasurements, got None")
            options["imu"] = imu
        elif imu is not None:
            raise ConfigError(f"RadarOdometry: back end {backend!r} does not use an IMU")
        if getattr(cls, "windowed", False):  # a smoother that can keep a fixed-lag window
            options["lag_s"] = lag_s
        self._pose0 = as_pose("initial_pose", initial_pose)
        self.backend = make_backend(backend, self._pose0, self.config, **options)
        self._steps = StepBuilder(extrinsics, self.config)
        self._bounds: OnlineBounds | None = None
        self.keep_history = keep_history
        self._history: list[PoseEstimate] = []
        self._t0: float | None = None
        self.frames = 0
        """Frames (or estimates) registered so far."""

    def register_frame(self, frame: Frame) -> OdometryUpdate:
        """Estimate the frame's ego-motion and return the newest body pose.

        Parameters
        ----------
        frame : Frame
            The next radar frame; later than the previous one.

        Returns
        -------
        OdometryUpdate
            The pose at the end of this frame's step and the frame's estimate.

        Raises
        ------
        DataFormatError
            If ``frame`` is not a Frame or is not later than the previous one.
        """
        if not isinstance(frame, Frame):
            raise DataFormatError(f"RadarOdometry.register_frame: expected a Frame, got {type(frame).__name__}")
        estimate = self.estimator.process_frame(frame)
        return self.register_estimate(estimate, frame.radar.frame_period_s)

    def register_estimate(self, estimate: EgoMotion, frame_period_s: float) -> OdometryUpdate:
        """Feed an ego-motion estimate made elsewhere (a point-cloud estimator, a recording).

        Parameters
        ----------
        estimate : EgoMotion
            The radar's estimate (radar frame), valid or not, later than the previous one.
        frame_period_s : float
            Nominal time between estimates [s]; sets the length of the first step.

        Returns
        -------
        OdometryUpdate

        Raises
        ------
        DataFormatError
            If the estimate is not an EgoMotion, is not later than the previous one, or a
            valid estimate's covariance is not a covariance.
        ConfigError
            If ``frame_period_s`` is not a positive number.
        """
        if not isinstance(estimate, EgoMotion):
            raise DataFormatError(f"RadarOdometry: expected an EgoMotion, got {type(estimate).__name__}")
        if self._bounds is None:
            self._bounds = OnlineBounds(frame_period_s)
        t_start, t_end = self._bounds.next(estimate.time_s)
        step = self._steps.push(estimate, t_start, t_end)
        if self._t0 is None:
            self._t0 = t_start
        pose = self.backend.add(step)
        self.frames += 1
        if self.keep_history:
            self._history.append(pose)
        return OdometryUpdate(pose, estimate)

    @property
    def pose(self) -> NDArray[np.float64]:
        """(4, 4) the newest body-to-world pose (the initial pose before any frame)."""
        return self._history[-1].pose.copy() if self._history else self._pose0.copy()

    def trajectory(self) -> Trajectory:
        """The online trajectory: the initial pose, then each pose as it was returned.

        Returns
        -------
        Trajectory
            ``frames + 1`` poses; covariances when every pose has one.

        Raises
        ------
        ConfigError
            If ``keep_history`` is off or no frame has been registered.
        """
        if not self.keep_history or not self._history or self._t0 is None:
            raise ConfigError("RadarOdometry.trajectory: expected keep_history=True and at least one frame")
        return online_trajectory(
            self._pose0, self._t0, self._history, self.config.initial_pose_std, f"online {self.backend.name}"
        )

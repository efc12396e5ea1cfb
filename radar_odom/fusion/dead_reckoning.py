"""Dead reckoning: plain SE(3) integration of the body twists, the reference every fusion
back end must beat."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from radar_odom.fusion.base import (
    FusionConfig,
    PoseEstimate,
    RadarStep,
    as_pose,
    propagate_pose_covariance,
    register_backend,
)
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.motion import se3_exp

__all__ = ["DeadReckoning"]


@register_backend("dead-reckoning")
class DeadReckoning:
    """``T_{k+1} = T_k exp(xi_k dt_k)`` with first-order covariance propagation.

    Parameters
    ----------
    initial_pose : (4, 4) body pose at the first boundary; identity when None.
    config : FusionConfig; only ``initial_pose_std`` is used.

    Raises
    ------
    ConfigError
        If ``initial_pose`` is not a rigid transform.
    """

    name: ClassVar[str]
    """Registered name, ``"dead-reckoning"``."""
    modes: ClassVar[tuple[str, ...]] = ("online",)
    """Causal by construction: the online poses are the only ones."""
    needs_imu: ClassVar[bool] = False

    def __init__(self, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self._poses = [as_pose("initial_pose", initial_pose)]
        self._covs = [self.config.initial_pose_std**2 * np.eye(6)]
        self._times: list[float] = []
        self._bridged = [False]

    def add(self, step: RadarStep) -> PoseEstimate:
        """Integrate one interval.

        Parameters
        ----------
        step : RadarStep
            Body twist [m/s, rad/s] over ``[t_start_s, t_end_s]`` and its covariance; the
            pose becomes ``T exp(xi dt)`` and its covariance is propagated with
            :func:`~radar_odom.fusion.base.propagate_pose_covariance`.

        Returns
        -------
        PoseEstimate
            The integrated pose at ``step.t_end_s``.
        """
        if not self._times:
            self._times.append(step.t_start_s)
        self._poses.append(self._poses[-1] @ se3_exp(step.twist * step.dt_s))
        self._covs.append(propagate_pose_covariance(self._covs[-1], step.twist, step.covariance, step.dt_s))
        self._times.append(step.t_end_s)
        self._bridged.append(not step.measured)
        return PoseEstimate(step.t_end_s, self._poses[-1].copy(), self._covs[-1].copy(), not step.measured)

    def trajectory(self) -> Trajectory:
        """The integrated trajectory with its propagated covariances.

        Returns
        -------
        Trajectory
            ``n_steps + 1`` poses at the step boundaries (one pose at time 0 before any step).
        """
        times = self._times or [0.0]
        return Trajectory(np.array(times), np.array(self._poses), np.array(self._covs), self.name, np.array(self._bridged))

"""Extended Kalman filter baseline: pose and body twist, measured by the radar twist.

The filter is an error-state EKF around a nominal pose kept as a 4 x 4 matrix: filterpy's
:class:`~filterpy.kalman.ExtendedKalmanFilter` holds the 12-vector
``x = (delta, xi)`` with ``delta`` (6,) the right perturbation of the pose
(``T = T_nominal exp(delta^)``, ordered translation then rotation) and ``xi`` (6,) the body
twist (v, omega). ``delta`` is folded into the nominal pose after every update, so it is
zero at every prediction.

Notes
-----
Process model (constant twist, random-walk twist):

    T_{k+1} = T_k exp(xi_k dt),    xi_{k+1} = xi_k + w,   w ~ N(0, diag(q) dt)

with the error-state Jacobian

    F = [[Ad(exp(-xi dt)), J_r(xi dt) dt], [0, I]].

Measurement: the body twist of the radar step, ``z = xi + n``, ``n ~ N(0, Sigma_z)``, so
``H = [0, I]``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError
from radar_odom.fusion.base import (
    FusionConfig,
    PoseEstimate,
    RadarStep,
    adjoint,
    as_pose,
    register_backend,
    se3_right_jacobian,
)
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.motion import se3_exp

__all__ = ["TwistEkf", "EkfBackend", "ekf_transition_jacobian", "ekf_measurement_jacobian", "ekf_measurement"]

STATE_DIM = 12
"""Error state: pose perturbation (6) and body twist (6)."""
MEAS_DIM = 6
"""Measurement: body twist (6)."""
_INITIAL_TWIST_VARIANCE = 1e4
"""Prior variance of the twist before the first measurement [SI^2] (uninformative)."""


def ekf_transition_jacobian(twist: ArrayLike, dt_s: float) -> NDArray[np.float64]:
    """(12, 12) Jacobian ``F`` of the error-state prediction over ``dt_s`` (see the module notes).

    Parameters
    ----------
    twist : (6,) array
        Body twist xi (v [m/s], omega [rad/s]).
    dt_s : float
        Prediction interval [s].

    Returns
    -------
    (12, 12) array
        ``[[Ad(exp(-xi dt)), J_r(xi dt) dt], [0, I]]``.
    """
    xi = np.asarray(twist, dtype=np.float64)
    f = np.eye(STATE_DIM)
    f[:6, :6] = adjoint(se3_exp(-xi * dt_s))
    f[:6, 6:] = se3_right_jacobian(xi * dt_s) * dt_s
    return f


def ekf_measurement(x: ArrayLike) -> NDArray[np.float64]:
    """(6,) predicted measurement ``h(x) = xi`` of a 12-vector state.

    Parameters
    ----------
    x : (12,) or (12, 1) array
        State ``(delta, xi)``.

    Returns
    -------
    (6,) array
        The twist part ``xi`` [m/s, rad/s] (a copy).
    """
    return np.asarray(x, dtype=np.float64).reshape(-1)[6:].copy()


def ekf_measurement_jacobian(x: ArrayLike) -> NDArray[np.float64]:
    """(6, 12) Jacobian ``H = [0, I]`` of :func:`ekf_measurement`.

    Parameters
    ----------
    x : (12,) or (12, 1) array
        State (unused: the measurement is linear).

    Returns
    -------
    (6, 12) array
        ``[0, I]``.
    """
    h = np.zeros((MEAS_DIM, STATE_DIM))
    h[:, 6:] = np.eye(MEAS_DIM)
    return h


class _ErrorStateEkf(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF whose state prediction is done outside (the nominal pose moves, delta stays 0)."""

    def predict_x(self, u: Any = 0) -> None:
        return None


class TwistEkf:
    """A small typed wrapper around filterpy's ExtendedKalmanFilter for pose and twist.

    Parameters
    ----------
    initial_pose : (4, 4) body pose at the start.
    initial_pose_std : prior standard deviation of the pose perturbation [m, rad].
    twist_psd : (6,) power spectral density of the twist random walk [SI^2 / s].

    Raises
    ------
    ConfigError
        If ``twist_psd`` is not 6 positive values or ``initial_pose`` is not a rigid transform.
    """

    def __init__(self, initial_pose: ArrayLike, initial_pose_std: float, twist_psd: ArrayLike) -> None:
        q = np.asarray(twist_psd, dtype=np.float64)
        if q.shape != (6,) or np.any(q <= 0):
            raise ConfigError(f"TwistEkf.twist_psd: expected 6 positive values, got {q!r}")
        self._q = q
        self._pose = as_pose("initial_pose", initial_pose)
        self._kf = _ErrorStateEkf(dim_x=STATE_DIM, dim_z=MEAS_DIM)
        self._kf.x = np.zeros((STATE_DIM, 1))
        self._kf.P = np.diag([initial_pose_std**2] * 6 + [_INITIAL_TWIST_VARIANCE] * 6)

    @property
    def pose(self) -> NDArray[np.float64]:
        """(4, 4) current body-to-world pose estimate (a copy)."""
        return self._pose.copy()

    @property
    def twist(self) -> NDArray[np.float64]:
        """(6,) current body twist estimate (v [m/s], omega [rad/s])."""
        return self._kf.x[6:, 0].copy()

    @property
    def covariance(self) -> NDArray[np.float64]:
        """(12, 12) covariance of (pose perturbation [m, rad], twist [m/s, rad/s])."""
        return np.array(self._kf.P, dtype=np.float64)

    def predict(self, dt_s: float) -> None:
        """Move the pose with the current twist over ``dt_s`` [s] and grow the covariance.

        Parameters
        ----------
        dt_s : float
            Prediction interval [s]; the twist's process noise is ``diag(twist_psd) dt_s``.
        """
        xi = self.twist
        self._kf.F = ekf_transition_jacobian(xi, dt_s)
        q = np.zeros((STATE_DIM, STATE_DIM))
        q[6:, 6:] = np.diag(self._q * dt_s)
        self._kf.Q = q
        self._kf.predict()
        self._pose = self._pose @ se3_exp(xi * dt_s)

    def update(self, twist: ArrayLike, covariance: ArrayLike) -> None:
        """Correct with a measured body twist (6,) and its covariance (6, 6).

        Parameters
        ----------
        twist : (6,) array
            Measured body twist (v [m/s], omega [rad/s]).
        covariance : (6, 6) array
            Its covariance [(m/s)^2, (rad/s)^2].
        """
        z = np.asarray(twist, dtype=np.float64).reshape(MEAS_DIM, 1)
        self._kf.update(z, ekf_measurement_jacobian, lambda x: ekf_measurement(x).reshape(MEAS_DIM, 1),
                        R=np.asarray(covariance, dtype=np.float64))
        delta = self._kf.x[:6, 0].copy()
        self._pose = self._pose @ se3_exp(delta)  # fold the error into the nominal pose (first-order reset)
        self._kf.x[:6, 0] = 0.0


@register_backend("ekf")
class EkfBackend:
    """Fusion back end around :class:`TwistEkf`: per step, update with the twist, then predict.

    Bridged steps (invalid estimates) are fed with their inflated covariance, so the filter
    coasts at nearly constant velocity through them.

    Parameters
    ----------
    initial_pose : (4, 4) array, optional
        Body pose at the first boundary; identity when None.
    config : FusionConfig, optional
        ``initial_pose_std`` and the twist random-walk densities are used.

    Raises
    ------
    ConfigError
        If ``initial_pose`` is not a rigid transform.
    """

    name: ClassVar[str]
    """Registered name, ``"ekf"``."""
    modes: ClassVar[tuple[str, ...]] = ("online",)
    """A filter: its poses are online estimates."""
    needs_imu: ClassVar[bool] = False

    def __init__(self, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        pose0 = as_pose("initial_pose", initial_pose)
        self.filter = TwistEkf(pose0, self.config.initial_pose_std, self.config.twist_psd)
        self._poses = [pose0]
        self._covs = [self.filter.covariance[:6, :6]]
        self._times: list[float] = []
        self._bridged = [False]

    def add(self, step: RadarStep) -> PoseEstimate:
        """One filter cycle for the interval.

        Parameters
        ----------
        step : RadarStep
            Its twist [m/s, rad/s] and covariance update the filter, which then predicts over
            ``step.dt_s`` [s].

        Returns
        -------
        PoseEstimate
            The predicted pose at ``step.t_end_s`` with its covariance.
        """
        if not self._times:
            self._times.append(step.t_start_s)
        self.filter.update(step.twist, step.covariance)
        self.filter.predict(step.dt_s)
        self._poses.append(self.filter.pose)
        self._covs.append(self.filter.covariance[:6, :6])
        self._times.append(step.t_end_s)
        self._bridged.append(not step.measured)
        return PoseEstimate(step.t_end_s, self._poses[-1].copy(), self._covs[-1].copy(), not step.measured)

    def trajectory(self) -> Trajectory:
        """Filtered poses at the boundaries with their marginal covariances.

        Returns
        -------
        Trajectory
            ``n_steps + 1`` poses with their (6, 6) pose covariances.
        """
        times = self._times or [0.0]
        return Trajectory(np.array(times), np.array(self._poses), np.array(self._covs), self.name, np.array(self._bridged))

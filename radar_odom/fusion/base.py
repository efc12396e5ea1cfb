"""What every fusion back end shares: the radar steps it consumes, the back-end protocol
and the registry of back ends by name.

Time layout
-----------
An :class:`~radar_odom.egomotion.base.EgoMotion` describes the radar's motion over one
update and refers to the midpoint of that update. The fused trajectory therefore has one
pose per update *boundary*: with estimate times ``t_0 < ... < t_{N-1}`` the boundaries are

    tau_0 = t_0 - (t_1 - t_0) / 2,   tau_k = (t_{k-1} + t_k) / 2,   tau_N = t_{N-1} + (t_{N-1} - t_{N-2}) / 2,

so that estimate ``k`` is the midpoint-time twist of the interval ``[tau_k, tau_{k+1}]``
and ``N`` estimates give ``N + 1`` poses.

Frames
------
The radar measures its own twist ``xi_r = (v_r, omega_r)``. With the extrinsics
``T_br = [[R_br, p_br], [0, 1]]`` (the radar's pose in the vehicle body frame) the body
pose is ``T_wb = T_wr T_br^-1`` and the body twist is ``xi_b = Ad(T_br) xi_r``:
``omega_b = R_br omega_r`` and ``v_b = R_br v_r + p_br x omega_b``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.egomotion.base import EgoMotion
from radar_odom.registry import registrar
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.motion import hat, se3_exp

__all__ = [
    "RadarStep",
    "FusionConfig",
    "FusionBackend",
    "BACKENDS",
    "register_backend",
    "adjoint",
    "ad",
    "se3_right_jacobian",
    "radar_to_body_twist",
    "interval_bounds",
    "make_steps",
    "apply_twist_prior",
    "propagate_pose_covariance",
    "as_pose",
]

_TWIST_VARIANCE_FLOOR = 1e-12
"""Smallest variance [SI^2] kept on a twist component, so that noiseless inputs stay invertible."""
_JACOBIAN_SERIES_TERMS = 20
"""Terms of the series of the SE(3) right Jacobian (ample for |xi dt| < 2)."""


@dataclass(frozen=True, eq=False)
class RadarStep:
    """One update interval as the back ends see it: the body twist over ``[t_start_s, t_end_s]``."""

    t_start_s: float
    """Start of the interval (pose boundary ``tau_k``) [s]."""
    t_end_s: float
    """End of the interval (pose boundary ``tau_{k+1}``) [s]."""
    twist: NDArray[np.float64]
    """(6,) body twist (v, omega) [m/s, rad/s] in the vehicle body frame."""
    covariance: NDArray[np.float64]
    """(6, 6) covariance of ``twist`` (order vx vy vz wx wy wz) [(m/s)^2, (rad/s)^2]."""
    measured: bool
    """True when the twist comes from a valid estimate; False when the interval was bridged."""

    @property
    def dt_s(self) -> float:
        """Length of the interval [s]."""
        return self.t_end_s - self.t_start_s


@dataclass(frozen=True)
class FusionConfig:
    """Options shared by the back ends.

    Raises
    ------
    ConfigError
        If ``robust`` is unknown, a positive field is not finite and positive, or
        ``twist_prior_std`` is not None or six finite positive values.
    """

    initial_pose_std: float = 1e-6
    """Standard deviation of the prior on the first pose (translation [m] and rotation [rad])."""
    accel_psd: float = 0.05
    """Power spectral density of the body acceleration in the constant-twist motion prior
    [m^2/s^3]: the twist's linear part performs a random walk of variance ``accel_psd * dt``."""
    angular_accel_psd: float = 1e-3
    """Power spectral density of the angular acceleration in the motion prior [rad^2/s^3]."""
    robust: str = "none"
    """Robust loss on the radar factors: ``none``, ``huber`` or ``cauchy`` (graph back ends)."""
    robust_k: float = 1.345
    """Tuning constant of the robust loss (in standard deviations)."""
    bridge_inflation: float = 10.0
    """Factor on the neighbours' covariance for a bridged (invalid) interval."""
    twist_prior_std: tuple[float, float, float, float, float, float] | None = (
        math.inf, math.inf, math.inf, 1.0, 1.0, 1.0
    )
    """Standard deviations of a wide zero-mean prior on every body twist (vx, vy, vz [m/s],
    wx, wy, wz [rad/s]; ``inf``: no prior on that component), fused with each radar estimate
    before any back end sees it (see :func:`apply_twist_prior`). The default bounds the
    rotation rates, which Doppler-only methods do not observe (a variance of 1e6), at what a
    road vehicle does (1 rad/s), and barely moves a rate measured well; there is no prior on
    the velocity (a zero-mean one would pull a measured speed, and through the lever arm the
    yaw rate). None turns it off."""
    nonholonomic_std_mps: float | None = None
    """When set, graph back ends add a vehicle prior: the body's lateral and vertical velocity
    (body y, z) are zero with this standard deviation [m/s]. Only for a body frame at a
    wheeled vehicle's rear axle with x forward; None (off) by default."""

    def __post_init__(self) -> None:
        if self.robust not in ("none", "huber", "cauchy"):
            raise ConfigError(f"FusionConfig.robust: expected 'none', 'huber' or 'cauchy', got {self.robust!r}")
        for name in ("initial_pose_std", "accel_psd", "angular_accel_psd", "robust_k", "bridge_inflation"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"FusionConfig.{name}: expected a finite positive number, got {value!r}")
        if self.twist_prior_std is not None:
            prior = np.asarray(self.twist_prior_std, dtype=np.float64)
            if prior.shape != (6,) or np.any(np.isnan(prior)) or np.any(prior <= 0) or np.all(np.isinf(prior)):
                raise ConfigError(
                    "FusionConfig.twist_prior_std: expected None or 6 positive values (inf: none), "
                    f"got {self.twist_prior_std!r}"
                )
        if self.nonholonomic_std_mps is not None and not (
            np.isfinite(self.nonholonomic_std_mps) and self.nonholonomic_std_mps > 0
        ):
            raise ConfigError(f"FusionConfig.nonholonomic_std_mps: expected None or > 0, got {self.nonholonomic_std_mps!r}")

    @property
    def twist_psd(self) -> NDArray[np.float64]:
        """(6,) diagonal power spectral density of the twist random walk (v then omega)
        [m^2/s^3 x 3, rad^2/s^3 x 3]."""
        return np.array([self.accel_psd] * 3 + [self.angular_accel_psd] * 3)


@runtime_checkable
class FusionBackend(Protocol):
    """A fusion back end: fed one radar step at a time, it returns a body trajectory.

    Implementations register with :data:`register_backend` and are constructed as
    ``cls(initial_pose, config, **options)`` (see :func:`~radar_odom.fusion.api.make_backend`).
    """

    name: ClassVar[str]
    """Registered name (set by :data:`register_backend`)."""

    def add(self, step: RadarStep) -> None:
        """Take in the next update interval (online back ends update their estimate here).

        Parameters
        ----------
        step : RadarStep
            The next interval, starting where the previous one ended: body twist
            [m/s, rad/s] and its (6, 6) covariance.
        """
        ...

    def trajectory(self) -> Trajectory:
        """The body trajectory at the interval boundaries so far.

        Returns
        -------
        Trajectory
            ``n_steps + 1`` body-to-world poses with (6, 6) covariances.
        """
        ...


BACKENDS: dict[str, type] = {}
"""Registered fusion back ends by name."""

register_backend = registrar(BACKENDS, "fusion back end")
"""Class decorator factory: ``@register_backend("name")`` registers a fusion back end class."""


def as_pose(name: str, value: ArrayLike | None) -> NDArray[np.float64]:
    """Validate a 4 x 4 rigid transform (identity when None); returns a new array.

    Parameters
    ----------
    name : str
        What the pose is, for the error message (e.g. ``"extrinsics"``).
    value : (4, 4) array or None
        Homogeneous transform ``[[R, p], [0, 1]]``, ``p`` in [m].

    Returns
    -------
    (4, 4) array
        A float64 copy (identity for None).

    Raises
    ------
    ConfigError
        If the value is not a finite 4 x 4 array, R is not a rotation (within 1e-6), or the
        last row is not (0, 0, 0, 1).
    """
    pose = np.eye(4) if value is None else np.array(value, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ConfigError(f"{name}: expected a finite 4 x 4 pose, got shape {pose.shape}")
    r = pose[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0 or not np.allclose(
        pose[3], [0, 0, 0, 1]
    ):
        raise ConfigError(f"{name}: expected a rigid transform [[R, p], [0, 1]] with R a rotation")
    return pose


def adjoint(pose: ArrayLike) -> NDArray[np.float64]:
    """(6, 6) adjoint ``Ad(T)`` of a pose for twists ordered (v, omega).

    Notes
    -----
    ``Ad(T) = [[R, [p]_x R], [0, R]]``, so that ``T exp(xi^) T^-1 = exp((Ad(T) xi)^)``.

    Parameters
    ----------
    pose : (4, 4) array
        Homogeneous transform ``[[R, p], [0, 1]]``, ``p`` in [m].

    Returns
    -------
    (6, 6) array
        ``Ad(T)``; applied to a twist (v [m/s], omega [rad/s]).
    """
    t = np.asarray(pose, dtype=np.float64)
    r, p = t[:3, :3], t[:3, 3]
    out = np.zeros((6, 6))
    out[:3, :3] = r
    out[:3, 3:] = hat(p) @ r
    out[3:, 3:] = r
    return out


def ad(twist: ArrayLike) -> NDArray[np.float64]:
    """(6, 6) small adjoint ``ad(xi) = [[[w]_x, [v]_x], [0, [w]_x]]`` for ``xi = (v, omega)``.

    Parameters
    ----------
    twist : (6,) array
        ``(v, omega)``, a twist [m/s, rad/s] or an increment [m, rad].

    Returns
    -------
    (6, 6) array
        ``ad(xi)``, so that ``ad(xi) eta`` is the Lie bracket ``[xi, eta]``.
    """
    xi = np.asarray(twist, dtype=np.float64)
    out = np.zeros((6, 6))
    out[:3, :3] = hat(xi[3:])
    out[:3, 3:] = hat(xi[:3])
    out[3:, 3:] = hat(xi[3:])
    return out


def se3_right_jacobian(twist: ArrayLike) -> NDArray[np.float64]:
    """(6, 6) right Jacobian of the SE(3) exponential for ``xi = (v, omega)``.

    Notes
    -----
    ``exp(xi + d) ~= exp(xi) exp(J_r(xi) d)`` with ``J_r(xi) = sum_n (-ad(xi))^n / (n + 1)!``,
    summed to 20 terms (exact to rounding for the per-update increments used here).

    Parameters
    ----------
    twist : (6,) array
        Increment ``xi = (v, omega)`` [m, rad] (a twist times a duration).

    Returns
    -------
    (6, 6) array
        ``J_r(xi)``.
    """
    a = -ad(twist)
    out = np.eye(6)
    term = np.eye(6)
    for n in range(1, _JACOBIAN_SERIES_TERMS):
        term = term @ a / (n + 1)
        out = out + term
    return out


def propagate_pose_covariance(
    cov_pose: NDArray[np.float64], twist: NDArray[np.float64], cov_twist: NDArray[np.float64], dt_s: float
) -> NDArray[np.float64]:
    """Covariance of ``T exp(xi dt)`` from those of ``T`` and ``xi`` (right perturbations, (v, omega)).

    Notes
    -----
    ``delta' = Ad(exp(-xi dt)) delta + J_r(xi dt) dt delta_xi``, the same Jacobians as the EKF.

    Parameters
    ----------
    cov_pose : (6, 6) array
        Covariance of the pose's right perturbation (translation [m^2], rotation [rad^2]).
    twist : (6,) array
        Body twist xi (v [m/s], omega [rad/s]) over the step.
    cov_twist : (6, 6) array
        Its covariance [(m/s)^2, (rad/s)^2].
    dt_s : float
        Step length [s].

    Returns
    -------
    (6, 6) array
        Covariance of the right perturbation of ``T exp(xi dt)``.
    """
    a = adjoint(se3_exp(-twist * dt_s))
    j = se3_right_jacobian(twist * dt_s) * dt_s
    return a @ cov_pose @ a.T + j @ cov_twist @ j.T


def radar_to_body_twist(
    twist_radar: ArrayLike, covariance_radar: ArrayLike, extrinsics: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The vehicle body's twist and covariance from the radar's.

    Parameters
    ----------
    twist_radar : (6,) radar twist (v, omega) in the radar frame [m/s, rad/s].
    covariance_radar : (6, 6) its covariance.
    extrinsics : (4, 4) radar pose in the body frame ``T_br``.

    Returns
    -------
    twist_body : (6,) ``Ad(T_br) xi_r``.
    covariance_body : (6, 6) ``Ad(T_br) Sigma_r Ad(T_br)^T``.
    """
    a = adjoint(extrinsics)
    return a @ np.asarray(twist_radar, dtype=np.float64), a @ np.asarray(covariance_radar, dtype=np.float64) @ a.T


def interval_bounds(times_s: ArrayLike) -> NDArray[np.float64]:
    """(N + 1,) pose boundary times ``tau`` around N estimate times (see the module notes).

    Parameters
    ----------
    times_s : (N,) array
        Estimate times [s], strictly increasing, N >= 2.

    Returns
    -------
    (N + 1,) array
        Midpoints between consecutive times, extended by half an interval at both ends [s].

    Raises
    ------
    DataFormatError
        If there are fewer than two times, or they are not finite and strictly increasing.
    """
    t = np.asarray(times_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise DataFormatError(
            f"fusion needs >= 2 estimates with strictly increasing finite times, got {t.size} times"
        )
    out = np.empty(t.size + 1)
    out[1:-1] = (t[:-1] + t[1:]) / 2
    out[0] = t[0] - (t[1] - t[0]) / 2
    out[-1] = t[-1] + (t[-1] - t[-2]) / 2
    return out


def _inverse_spd(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a symmetric positive definite matrix, through its correlation matrix.

    Scaling by the diagonal first (Jacobi) keeps the inverse accurate when the variances
    span many decades (a Doppler-only estimate: 1e-6 (m/s)^2 next to 1e6 (rad/s)^2).
    """
    d = np.sqrt(np.diag(matrix))
    inv = np.linalg.inv(matrix / np.outer(d, d)) / np.outer(d, d)
    return (inv + inv.T) / 2


def apply_twist_prior(
    twist: ArrayLike, covariance: ArrayLike, prior_information: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fuse a twist estimate with a zero-mean Gaussian prior given by its information matrix.

    Parameters
    ----------
    twist : (6,) array
        Estimated twist (v [m/s], omega [rad/s]).
    covariance : (6, 6) array
        Its covariance, symmetric positive definite.
    prior_information : (6,) or (6, 6) array
        Inverse covariance of the prior ``N(0, Lambda_0^-1)``; a (6,) array is its diagonal
        (0 where there is no prior) [SI^-2].

    Returns
    -------
    twist : (6,) array
        ``P (Sigma^-1 x)`` with ``P = (Sigma^-1 + Lambda_0)^-1``.
    covariance : (6, 6) array
        ``P``. A component with a variance far above the prior's ends at the prior (value 0,
        the prior's variance); one far below it is unchanged to first order.
    """
    x = np.asarray(twist, dtype=np.float64)
    cov = np.asarray(covariance, dtype=np.float64)
    prior = np.asarray(prior_information, dtype=np.float64)
    prior = np.diag(prior) if prior.ndim == 1 else prior
    info = _inverse_spd(cov)
    post = _inverse_spd(info + prior)
    return post @ (info @ x), post


def make_steps(
    estimates: Sequence[EgoMotion],
    extrinsics: ArrayLike | None = None,
    bridge_inflation: float = 10.0,
    twist_prior_std: ArrayLike | None = None,
) -> list[RadarStep]:
    """Radar steps in the body frame from a sequence of ego-motion estimates.

    Parameters
    ----------
    estimates : sequence of EgoMotion, strictly increasing times, at least two and one valid.
    extrinsics : (4, 4) radar pose in the body frame; identity (body = radar) when None.
    bridge_inflation : factor on the covariance of a bridged interval.
    twist_prior_std : (6,) standard deviations of a zero-mean prior on the body twist, fused
        with each valid estimate (:func:`apply_twist_prior`, in the radar frame with the prior
        mapped there, where the estimate's covariance is best conditioned); none when None.

    Returns
    -------
    list of RadarStep, one per estimate. An invalid estimate claims nothing; its interval
    is bridged at constant velocity with the mean twist of the nearest valid estimates
    before and after it, and a covariance of ``bridge_inflation`` times their mean
    covariance plus the square of their difference; such a step has ``measured = False``.
    Does not modify its inputs.

    Raises
    ------
    DataFormatError
        If an item is not an :class:`~radar_odom.egomotion.base.EgoMotion` or the times are
        not strictly increasing (at least two).
    EstimationError
        If no estimate is valid.
    ConfigError
        If ``extrinsics`` is not a rigid transform.
    """
    if not all(isinstance(e, EgoMotion) for e in estimates):
        raise DataFormatError("fusion: expected a sequence of EgoMotion")
    bounds = interval_bounds([e.time_s for e in estimates])
    t_br = as_pose("extrinsics", extrinsics)
    valid = [bool(e.valid and np.all(np.isfinite(e.twist)) and np.all(np.isfinite(e.covariance))) for e in estimates]
    if not any(valid):
        raise EstimationError(f"fusion: expected at least one valid estimate, got 0 of {len(estimates)}")
    prior_radar = None
    if twist_prior_std is not None:  # the body prior's information seen from the radar: A^T Lambda_b A
        a = adjoint(t_br)
        prior_radar = a.T @ np.diag(1.0 / np.asarray(twist_prior_std, dtype=np.float64) ** 2) @ a
    body: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = []
    for e, ok in zip(estimates, valid):
        if not ok:
            body.append(None)
            continue
        cov = (e.covariance + e.covariance.T) / 2 + _TWIST_VARIANCE_FLOOR * np.eye(6)
        twist_r = e.twist
        if prior_radar is not None:  # in the radar frame, where the covariance is best conditioned
            twist_r, cov = apply_twist_prior(twist_r, cov, prior_radar)
        body.append(radar_to_body_twist(twist_r, cov, t_br))
    idx_valid = np.flatnonzero(valid)
    steps = []
    for k, item in enumerate(body):
        if item is None:
            before = idx_valid[idx_valid < k]
            after = idx_valid[idx_valid > k]
            nbrs = [body[int(before[-1])]] if before.size else []
            nbrs += [body[int(after[0])]] if after.size else []
            twists = np.array([n[0] for n in nbrs])  # type: ignore[index]
            twist = twists.mean(axis=0)
            spread = np.diag(np.ptp(twists, axis=0) ** 2)
            cov = bridge_inflation * np.mean([n[1] for n in nbrs], axis=0) + spread  # type: ignore[index]
            steps.append(RadarStep(float(bounds[k]), float(bounds[k + 1]), twist, cov, False))
        else:
            steps.append(RadarStep(float(bounds[k]), float(bounds[k + 1]), item[0], item[1], True))
    return steps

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
from dataclasses import dataclass, field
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
    "StepBuilder",
    "OnlineBounds",
    "PoseEstimate",
    "VehicleDynamics",
    "VehicleModel",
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
    radar_twist: NDArray[np.float64] | None = None
    """(6,) the radar's own estimate (radar frame, before any prior) for back ends that model
    the lever arm themselves (``gtsam-imu``, ``ekf-imu``); None for a bridged step."""
    radar_covariance: NDArray[np.float64] | None = None
    """(6, 6) its covariance; None for a bridged step."""
    extrinsics: NDArray[np.float64] | None = None
    """(4, 4) radar pose in the body frame ``T_br``; None for a bridged step."""

    @property
    def dt_s(self) -> float:
        """Length of the interval [s]."""
        return self.t_end_s - self.t_start_s


@dataclass(frozen=True)
class VehicleDynamics:
    """The motion a platform makes, stated in physical terms; the motion prior follows from it.

    The prior of every back end models the body twist as a random walk driven by white
    acceleration noise of power spectral density ``q`` (:attr:`FusionConfig.twist_psd`). A
    real acceleration of standard deviation ``sigma`` that stays correlated for about ``tau``
    (an exponential autocorrelation) changes the velocity over a long time ``T`` by a variance
    of ``2 sigma^2 tau T``, so ``q = 2 sigma^2 tau``. The presets are what the platforms do;
    ``evaluation/fusion_prior_sweep.py`` draws the ATE of the built-in scenes against a
    factor on ``q`` to show that the car preset sits where the trajectories do not depend on it.

    Raises
    ------
    ConfigError
        If a field is not a finite positive number.
    """

    accel_std_mps2: float = 1.5
    """Standard deviation of the body's linear acceleration [m/s^2] (a car: gentle braking
    and accelerating about 1-2 m/s^2, hard braking 5-8)."""
    angular_accel_std_radps2: float = 1.0
    """Standard deviation of the body's angular acceleration [rad/s^2] (a car: a lane change
    reaches 0.3 rad/s of yaw rate in about 0.3 s, and road bumps pitch and roll the body at
    rates that change by 0.1 rad/s within 0.1 s)."""
    correlation_time_s: float = 1.0
    """How long an acceleration typically lasts [s] (a manoeuvre)."""

    def __post_init__(self) -> None:
        for name in ("accel_std_mps2", "angular_accel_std_radps2", "correlation_time_s"):
            _require_positive("VehicleDynamics", name, getattr(self, name))

    @classmethod
    def car(cls) -> "VehicleDynamics":
        """A road vehicle: 1.5 m/s^2, 1 rad/s^2, manoeuvres of about 1 s (the default)."""
        return cls(1.5, 1.0, 1.0)

    @classmethod
    def handheld(cls) -> "VehicleDynamics":
        """A rig carried by a person: 3 m/s^2, 3 rad/s^2, steps and turns of about 0.3 s."""
        return cls(3.0, 3.0, 0.3)

    @property
    def twist_psd(self) -> NDArray[np.float64]:
        """(6,) ``q = 2 sigma^2 tau`` for (v, omega) [m^2/s^3 x 3, rad^2/s^3 x 3]."""
        lin = 2 * self.accel_std_mps2**2 * self.correlation_time_s
        ang = 2 * self.angular_accel_std_radps2**2 * self.correlation_time_s
        return np.array([lin] * 3 + [ang] * 3)


@dataclass(frozen=True)
class VehicleModel:
    """A wheeled vehicle whose body frame sits at the rear axle, x forward, z up.

    Such a body barely moves vertically, rolls or pitches, and slides sideways only as much
    as its rear tyres need slip angle to carry the lateral acceleration: in a steady turn
    the rear axle's velocity points outwards by ``beta = D a_y`` with ``a_y = vx wz`` (the
    rear axle's cornering compliance ``D``: 1.5-4.5 deg/g for passenger cars, i.e.
    0.0027-0.008 rad per m/s^2; 0.0045 fitted on a recorded RadarScenes drive by
    ``python evaluation/side_slip_fit.py``). The model's lateral statement is therefore

        vy + D0 vx^2 wz = 0  with standard deviation  sqrt(s0^2 + (sD vx^2 wz)^2),

    ``D0`` the stated compliance (default the middle of passenger cars' range), ``sD``
    its uncertainty and ``s0`` the slip of straight driving (thrust angle, road camber,
    crosswind; it grows with the speed): tight on a straight road, loose in a turn, where the yaw rate must come from elsewhere (a
    gyroscope, the estimator's own rotation). With the vertical, roll and pitch statements
    these enter as a prior fused once with each radar estimate (in information form, see
    :class:`StepBuilder`). Through the radar's lever arm this gives the yaw rate from the
    lateral velocity of a radar that does not observe rotation (Kellner et al., ITSC 2013:
    a single Doppler radar mounted away from the rear axle), and a 3-D estimator's own
    rotation combines with it by its covariance: nothing is counted twice.

    Raises
    ------
    ConfigError
        If a standard deviation is not a finite positive number, or
        ``slip_compliance_rad_per_mps2`` is not a finite number.
    """

    lateral_std_mps: float = 0.01
    """Body lateral velocity at the rear axle on a straight road at walking pace [m/s]; with
    speed it grows as ``straight_slip_angle_std_rad`` says."""
    straight_slip_angle_std_rad: float = 0.002
    """Slip angle of straight driving [rad] (0.11 deg: the rear axle's thrust angle within
    alignment tolerances, road camber and crosswind, a side force of 1-2 % of the weight):
    on a straight road the lateral statement's std is ``hypot(lateral_std_mps, this |vx|)``,
    0.022 m/s at 10 m/s, 0.041 m/s at 20 m/s."""
    vertical_std_mps: float = 0.05
    """Body vertical velocity [m/s] (suspension travel)."""
    roll_rate_std_radps: float = 0.05
    """Body roll rate [rad/s]."""
    pitch_rate_std_radps: float = 0.05
    """Body pitch rate [rad/s] (braking and bumps)."""
    slip_compliance_rad_per_mps2: float = math.radians(3.0) / 9.80665
    """Stated rear-axle cornering compliance ``D0`` [rad per m/s^2]: the slip angle per unit
    lateral acceleration, outwards. Default 3 deg/g (0.0053), the middle of passenger
    cars' range; a user who has measured the car's sets it here (0: no slip expected)."""
    slip_compliance_std_rad_per_mps2: float = math.radians(1.5) / 9.80665
    """Uncertainty ``sD`` of the compliance [rad per m/s^2]: 1.5 deg/g (0.0027), so that
    ``D0 +- sD`` spans passenger cars' 1.5-4.5 deg/g."""

    def __post_init__(self) -> None:
        for name in ("lateral_std_mps", "vertical_std_mps", "roll_rate_std_radps", "pitch_rate_std_radps",
                     "slip_compliance_std_rad_per_mps2", "straight_slip_angle_std_rad"):
            _require_positive("VehicleModel", name, getattr(self, name))
        d0 = self.slip_compliance_rad_per_mps2
        if isinstance(d0, bool) or not isinstance(d0, (int, float)) or not math.isfinite(d0):
            raise ConfigError(f"VehicleModel.slip_compliance_rad_per_mps2: expected a finite number, got {d0!r}")

    @property
    def twist_std(self) -> NDArray[np.float64]:
        """(6,) prior standard deviations on (vx, vy, vz, wx, wy, wz) standing still on a
        straight road; inf where there is none (the lateral one at speed and in a turn:
        :meth:`lateral`)."""
        return np.array(
            [math.inf, self.lateral_std_mps, self.vertical_std_mps, self.roll_rate_std_radps,
             self.pitch_rate_std_radps, math.inf]
        )

    def lateral(self, vx_mps: float, yaw_rate_radps: float) -> tuple[float, float]:
        """The lateral statement ``vy + c wz = 0 +- std`` at a forward speed and yaw rate.

        Parameters
        ----------
        vx_mps : float
            Forward speed of the body [m/s] (the linearisation point of ``vx^2``).
        yaw_rate_radps : float
            Yaw rate [rad/s] (sets how loose the statement is).

        Returns
        -------
        c : float
            ``D0 vx |vx|`` [m]: the coefficient of ``wz`` (``vx^2`` going forwards).
        std : float
            ``sqrt(s0^2 + (sD vx^2 wz)^2)`` with ``s0 = hypot(lateral_std_mps,
            straight_slip_angle_std_rad vx)`` [m/s].
        """
        vx = float(vx_mps)
        v2 = vx * abs(vx)  # vx |vx|: reversing, the slip keeps its side
        c = self.slip_compliance_rad_per_mps2 * v2
        straight = math.hypot(self.lateral_std_mps, self.straight_slip_angle_std_rad * vx)
        return c, math.hypot(straight, self.slip_compliance_std_rad_per_mps2 * v2 * float(yaw_rate_radps))


def _require_positive(owner: str, name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{owner}.{name}: expected a finite positive number, got {value!r}")


@dataclass(frozen=True)
class FusionConfig:
    """Options shared by the back ends.

    Raises
    ------
    ConfigError
        If ``robust`` is unknown, a positive field is not finite and positive,
        ``twist_prior_std`` is not None or six positive values, or ``dynamics`` / ``vehicle``
        have the wrong type.
    """

    initial_pose_std: float = 1e-6
    """Standard deviation of the prior on the first pose (translation [m] and rotation [rad])."""
    dynamics: VehicleDynamics = field(default_factory=VehicleDynamics.car)
    """The platform's stated dynamics; they set the motion prior's process noise
    (:attr:`twist_psd`)."""
    vehicle: VehicleModel | None = None
    """The wheeled-vehicle model (body at the rear axle, x forward), or None for a free
    body. ``radar-odom evaluate`` turns it on for its car drives."""
    robust: str = "huber"
    """Robust loss on the radar factors of the graph back ends: ``none``, ``huber`` or
    ``cauchy``. Huber by default: per-frame estimates have heavier tails than their claimed
    covariances (cells holding several scatterers, wrong integer cycles), and a quadratic
    loss lets one confident outlier bend the whole smoothed trajectory; Huber costs about 5 %
    of efficiency on Gaussian data. ``tests/test_fusion_backends.py`` compares the losses on
    a drive with outliers."""
    robust_k: float = 1.345
    """Tuning constant of the robust loss (in standard deviations)."""
    bridge_inflation: float = 10.0
    """Factor on the last valid estimate's covariance for a bridged (invalid) interval; the
    motion prior's growth since that estimate is added on top."""
    twist_prior_std: tuple[float, float, float, float, float, float] | None = (
        math.inf, math.inf, math.inf, 1.0, 1.0, 1.0
    )
    """Standard deviations of a wide zero-mean prior on every body twist (vx, vy, vz [m/s],
    wx, wy, wz [rad/s]; ``inf``: no prior on that component), fused with each radar estimate
    before any back end sees it (see :class:`StepBuilder`). The default bounds the rotation
    rates, which Doppler-only methods do not observe (a variance of 1e6), at what a road
    vehicle does (1 rad/s), and barely moves a rate measured well; there is no prior on the
    velocity (a zero-mean one would pull a measured speed). None turns it off."""
    gate_probability: float = 0.9999
    """Innovation gate of the filters: a radar twist whose normalised innovation exceeds the
    chi-square quantile of this probability (degrees of freedom: the observed components) is
    rejected as an outlier."""

    def __post_init__(self) -> None:
        if self.robust not in ("none", "huber", "cauchy"):
            raise ConfigError(f"FusionConfig.robust: expected 'none', 'huber' or 'cauchy', got {self.robust!r}")
        for name in ("initial_pose_std", "robust_k", "bridge_inflation"):
            _require_positive("FusionConfig", name, getattr(self, name))
        if not 0.0 < self.gate_probability < 1.0:
            raise ConfigError(f"FusionConfig.gate_probability: expected in (0, 1), got {self.gate_probability!r}")
        if not isinstance(self.dynamics, VehicleDynamics):
            raise ConfigError(f"FusionConfig.dynamics: expected a VehicleDynamics, got {type(self.dynamics).__name__}")
        if self.vehicle is not None and not isinstance(self.vehicle, VehicleModel):
            raise ConfigError(f"FusionConfig.vehicle: expected a VehicleModel or None, got {type(self.vehicle).__name__}")
        if self.twist_prior_std is not None:
            prior = np.asarray(self.twist_prior_std, dtype=np.float64)
            if prior.shape != (6,) or np.any(np.isnan(prior)) or np.any(prior <= 0) or np.all(np.isinf(prior)):
                raise ConfigError(
                    "FusionConfig.twist_prior_std: expected None or 6 positive values (inf: none), "
                    f"got {self.twist_prior_std!r}"
                )

    @property
    def twist_psd(self) -> NDArray[np.float64]:
        """(6,) diagonal power spectral density of the twist random walk (v then omega)
        [m^2/s^3 x 3, rad^2/s^3 x 3], from :attr:`dynamics`."""
        return self.dynamics.twist_psd

    @property
    def body_prior_information(self) -> NDArray[np.float64] | None:
        """(6,) diagonal information of the zero-mean body-twist prior on a straight road:
        the tighter of ``twist_prior_std`` and the vehicle model per component (0 where
        neither says anything); None when there is none. In a turn the vehicle's lateral
        statement loosens and couples vy with wz: :meth:`body_prior_information_at`."""
        stds = []
        if self.twist_prior_std is not None:
            stds.append(np.asarray(self.twist_prior_std, dtype=np.float64))
        if self.vehicle is not None:
            stds.append(self.vehicle.twist_std)
        if not stds:
            return None
        return 1.0 / np.min(stds, axis=0) ** 2

    def body_prior_information_at(self, body_twist: ArrayLike) -> NDArray[np.float64] | None:
        """(6, 6) information of the body-twist prior at a body twist (v, omega).

        As :attr:`body_prior_information`, but the vehicle model's lateral statement is the
        row ``vy + c wz = 0`` of :meth:`VehicleModel.lateral` at the twist's forward speed and
        yaw rate; None when there is no prior.

        Parameters
        ----------
        body_twist : (6,) array
            Where to take ``vx`` and ``wz`` [m/s, rad/s].

        Returns
        -------
        (6, 6) array or None
        """
        diag = self.body_prior_information
        if diag is None:
            return None
        if self.vehicle is None:
            return np.diag(diag)
        stds = [self.vehicle.twist_std.copy()]
        stds[0][1] = math.inf
        if self.twist_prior_std is not None:
            stds.append(np.asarray(self.twist_prior_std, dtype=np.float64))
        info = np.diag(1.0 / np.min(stds, axis=0) ** 2)
        twist = np.asarray(body_twist, dtype=np.float64)
        c, std = self.vehicle.lateral(twist[0], twist[5])
        row = np.zeros(6)
        row[1], row[5] = 1.0, c
        return info + np.outer(row, row) / std**2


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """The newest pose as an online back end knows it right after a step (causal)."""

    time_s: float
    """Time of the pose (the step's end) [s]."""
    pose: NDArray[np.float64]
    """(4, 4) body-to-world pose (translation [m])."""
    covariance: NDArray[np.float64] | None
    """(6, 6) covariance of its right perturbation (translation [m^2], rotation [rad^2]), or None."""
    bridged: bool
    """True when the step that led here had no valid radar estimate."""


@runtime_checkable
class FusionBackend(Protocol):
    """A fusion back end: fed one radar step at a time, it returns a body trajectory.

    Implementations register with :data:`register_backend`, are constructed as
    ``cls(initial_pose, config, **options)`` (see :func:`~radar_odom.fusion.api.make_backend`)
    and answer capability questions through class attributes, so that pipelines never
    know back ends by name.
    """

    name: ClassVar[str]
    """Registered name (set by :data:`register_backend`)."""
    modes: ClassVar[tuple[str, ...]]
    """What it can give: ``"online"`` (the newest pose after each step, from the past only)
    and/or ``"smoothed"`` (every pose from all the steps so far)."""
    needs_imu: ClassVar[bool]
    """True when it is constructed with ``imu=ImuMeasurements``."""

    def add(self, step: RadarStep) -> PoseEstimate:
        """Take in the next update interval and return the newest pose as known now.

        Parameters
        ----------
        step : RadarStep
            The next interval, starting where the previous one ended: body twist
            [m/s, rad/s] and its (6, 6) covariance.

        Returns
        -------
        PoseEstimate
            The pose at ``step.t_end_s`` from this and the earlier steps only.
        """
        ...

    def trajectory(self) -> Trajectory:
        """The body trajectory at the interval boundaries so far (smoothed where the back
        end smooths, else the online poses).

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


_UNINFORMED_STD = (30.0, 30.0, 30.0, 1.0, 1.0, 1.0)
"""Standard deviations of a bridged step before any valid estimate [m/s, rad/s]: zero twist,
claiming nothing a road vehicle or a person could not exceed."""
_PSD_TOLERANCE = 1e-9
"""Relative tolerance on negative eigenvalues of a claimed covariance (rounding)."""


def _check_covariance(estimate: EgoMotion) -> NDArray[np.float64]:
    """The symmetrised covariance of a valid estimate; a clear error when it is not one."""
    cov = np.asarray(estimate.covariance, dtype=np.float64)
    sym = (cov + cov.T) / 2
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12 * max(float(np.max(np.abs(cov))), 1.0)):
        raise DataFormatError(
            f"fusion: the estimate at t = {estimate.time_s:.6f} s claims valid, but its covariance "
            "is not symmetric"
        )
    eig = np.linalg.eigvalsh(sym)
    if eig[0] < -_PSD_TOLERANCE * max(eig[-1], 0.0):
        raise DataFormatError(
            f"fusion: the estimate at t = {estimate.time_s:.6f} s claims valid, but its covariance is "
            f"not positive semi-definite (eigenvalues {eig[0]:.3g} .. {eig[-1]:.3g}); expected a covariance"
        )
    if eig[-1] <= 0:
        raise DataFormatError(
            f"fusion: the estimate at t = {estimate.time_s:.6f} s claims valid with a zero covariance; "
            "expected a covariance with at least one positive variance"
        )
    return sym


def _is_valid(estimate: EgoMotion) -> bool:
    """True for an estimate that claims something; a valid one with non-finite numbers is an error."""
    if not estimate.valid:
        return False
    if not (np.all(np.isfinite(estimate.twist)) and np.all(np.isfinite(estimate.covariance))):
        raise DataFormatError(
            f"fusion: the estimate at t = {estimate.time_s:.6f} s claims valid but holds non-finite numbers "
            "(NaN or inf in its twist or covariance); expected finite values (an unobserved component has a "
            "large finite variance, e.g. 1e6), or valid=False"
        )
    return True


class StepBuilder:
    """Radar estimates to body-frame :class:`RadarStep` objects, one at a time and causally.

    Each valid estimate is fused, in information form and in the radar frame (where its
    covariance is best conditioned), with the zero-mean body-twist prior of the
    configuration (:meth:`FusionConfig.body_prior_information_at`: the rotation bound and,
    when set, the vehicle model, whose lateral statement is taken at the speed and yaw rate
    of a first fusion with its straight-road form), then mapped to the body with the
    extrinsics. An invalid
    estimate claims nothing: its interval is bridged from the past only, at the last valid
    body twist with ``bridge_inflation`` times its covariance plus the motion prior's growth
    since it (``twist_psd * elapsed``); before any valid estimate, at zero twist with
    :data:`_UNINFORMED_STD`.

    Parameters
    ----------
    extrinsics : (4, 4) array, optional
        Radar pose in the body frame ``T_br``; identity (body = radar) when None.
    config : FusionConfig, optional
        Priors and bridging; defaults when None.

    Raises
    ------
    ConfigError
        If ``extrinsics`` is not a rigid transform.
    """

    def __init__(self, extrinsics: ArrayLike | None = None, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self.extrinsics = as_pose("extrinsics", extrinsics)
        self._adjoint = adjoint(self.extrinsics)
        info = self.config.body_prior_information
        # The body prior's information seen from the radar: A^T Lambda_b A.
        self._prior_radar = None if info is None else self._adjoint.T @ np.diag(info) @ self._adjoint
        self._vehicle = self.config.vehicle is not None
        self._last: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None

    def push(self, estimate: EgoMotion, t_start_s: float, t_end_s: float) -> RadarStep:
        """The body step of one estimate over ``[t_start_s, t_end_s]``.

        Parameters
        ----------
        estimate : EgoMotion
            The radar's estimate of this interval (valid or not).
        t_start_s, t_end_s : float
            The interval's boundaries [s], ``t_end_s > t_start_s``.

        Returns
        -------
        RadarStep
            ``measured = True`` with the fused body twist for a valid estimate; the bridged
            step otherwise.

        Raises
        ------
        DataFormatError
            If ``estimate`` is not an EgoMotion, the interval is empty, or a valid estimate's
            covariance is not a covariance (asymmetric or not positive semi-definite).
        """
        if not isinstance(estimate, EgoMotion):
            raise DataFormatError(f"fusion: expected an EgoMotion, got {type(estimate).__name__}")
        if not (math.isfinite(t_start_s) and math.isfinite(t_end_s) and t_end_s > t_start_s):
            raise DataFormatError(f"fusion: expected an interval with t_end > t_start, got [{t_start_s}, {t_end_s}]")
        t_mid = (t_start_s + t_end_s) / 2
        if not _is_valid(estimate):
            if self._last is None:
                twist, cov = np.zeros(6), np.diag(np.square(_UNINFORMED_STD))
            else:
                t_last, twist, cov_last = self._last
                cov = self.config.bridge_inflation * cov_last + np.diag(self.config.twist_psd) * max(t_mid - t_last, 0.0)
            return RadarStep(float(t_start_s), float(t_end_s), twist.copy(), cov, False)
        cov_r = _check_covariance(estimate) + _TWIST_VARIANCE_FLOOR * np.eye(6)
        twist_r = estimate.twist
        if self._vehicle:
            # The vehicle's lateral statement depends on the speed and yaw rate it constrains:
            # fuse with its straight-road form (the D0 vx^2 coupling at the estimate's speed,
            # std s0), then again, from the estimate, at the speed and yaw rate that gave.
            speed = (self._adjoint @ apply_twist_prior(twist_r, cov_r, self._prior_radar)[0])[0]
            straight = self.config.body_prior_information_at([speed, 0.0, 0.0, 0.0, 0.0, 0.0])
            first, _ = apply_twist_prior(twist_r, cov_r, self._adjoint.T @ straight @ self._adjoint)
            info_b = self.config.body_prior_information_at(self._adjoint @ first)
            twist_r, cov_r = apply_twist_prior(twist_r, cov_r, self._adjoint.T @ info_b @ self._adjoint)
        elif self._prior_radar is not None:
            twist_r, cov_r = apply_twist_prior(twist_r, cov_r, self._prior_radar)
        twist_b, cov_b = self._adjoint @ twist_r, self._adjoint @ cov_r @ self._adjoint.T
        cov_b = (cov_b + cov_b.T) / 2
        self._last = (t_mid, twist_b, cov_b)
        return RadarStep(
            float(t_start_s), float(t_end_s), twist_b, cov_b, True,
            estimate.twist, (estimate.covariance + estimate.covariance.T) / 2, self.extrinsics,
        )


class OnlineBounds:
    """Step boundaries for estimates that arrive one at a time (nothing from the future).

    A step starts where the previous one ended and ends half the last spacing of estimate
    times after its estimate; the first spans ``first_interval_s`` centred on its estimate.
    With evenly spaced estimates these are the boundaries of :func:`interval_bounds`.

    Parameters
    ----------
    first_interval_s : float
        Length of the first step [s] (a frame period).

    Raises
    ------
    ConfigError
        If ``first_interval_s`` is not a finite positive number.
    """

    def __init__(self, first_interval_s: float) -> None:
        _require_positive("OnlineBounds", "first_interval_s", first_interval_s)
        self.first_interval_s = float(first_interval_s)
        self._last_time: float | None = None
        self._end: float | None = None

    def next(self, time_s: float) -> tuple[float, float]:
        """Boundaries ``(t_start, t_end)`` of the step of an estimate at ``time_s``.

        Parameters
        ----------
        time_s : float
            The estimate's time [s], later than the previous one's.

        Returns
        -------
        (float, float)
            The step's start and end [s].

        Raises
        ------
        DataFormatError
            If ``time_s`` is not finite or not later than the previous estimate's time (or
            not later than the previous step's end).
        """
        if not math.isfinite(time_s):
            raise DataFormatError(f"fusion: expected a finite estimate time, got {time_s!r}")
        if self._last_time is None or self._end is None:
            start, end = time_s - self.first_interval_s / 2, time_s + self.first_interval_s / 2
        else:
            if not (time_s > self._last_time and time_s > self._end):
                raise DataFormatError(
                    f"fusion: estimate times must increase past the previous step's end; got "
                    f"{time_s:.6f} s after an estimate at {self._last_time:.6f} s (step end {self._end:.6f} s)"
                )
            start = self._end
            end = time_s + (time_s - self._last_time) / 2
        self._last_time, self._end = float(time_s), float(end)
        return float(start), float(end)


def make_steps(
    estimates: Sequence[EgoMotion],
    extrinsics: ArrayLike | None = None,
    config: FusionConfig | None = None,
) -> list[RadarStep]:
    """Radar steps in the body frame from a sequence of ego-motion estimates (batch use).

    The boundaries are those of :func:`interval_bounds`; each step is made by one
    :class:`StepBuilder`, so a step depends only on its own and earlier estimates (invalid
    ones are bridged from the past).

    Parameters
    ----------
    estimates : sequence of EgoMotion
        Strictly increasing times, at least two, at least one valid.
    extrinsics : (4, 4) array, optional
        Radar pose in the body frame; identity (body = radar) when None.
    config : FusionConfig, optional
        Priors and bridging; defaults when None.

    Returns
    -------
    list of RadarStep
        One per estimate. Does not modify its inputs.

    Raises
    ------
    DataFormatError
        If an item is not an :class:`~radar_odom.egomotion.base.EgoMotion`, the times are
        not strictly increasing (at least two), or a valid estimate's covariance is not one.
    EstimationError
        If no estimate is valid.
    ConfigError
        If ``extrinsics`` is not a rigid transform.
    """
    if not all(isinstance(e, EgoMotion) for e in estimates):
        raise DataFormatError("fusion: expected a sequence of EgoMotion")
    bounds = interval_bounds([e.time_s for e in estimates])
    if not any(_is_valid(e) for e in estimates):
        raise EstimationError(f"fusion: expected at least one valid estimate, got 0 of {len(estimates)}")
    builder = StepBuilder(extrinsics, config)
    return [builder.push(e, float(bounds[k]), float(bounds[k + 1])) for k, e in enumerate(estimates)]

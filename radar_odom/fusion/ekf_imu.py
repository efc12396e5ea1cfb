"""Radar-inertial odometry with an error-state EKF propagated by the IMU (``ekf-imu``).

In the spirit of Doer & Trommer's ``ekf_rio``: the IMU samples drive the prediction between
the radar steps, and each radar step's own twist (radar frame, before any prior) corrects
the velocity, the attitude through the velocity's direction, and the gyroscope bias.

State
-----
Nominal: rotation ``R`` (body to world), position ``p`` [m] and velocity ``v`` [m/s] in the
world frame, accelerometer bias ``b_a`` [m/s^2] and gyroscope bias ``b_g`` [rad/s]. The
15-dim error state ``dx = (dp, dv, dtheta, db_a, db_g)`` relates the nominal to the true
state by

    p_t = p + dp,   v_t = v + dv,   R_t = R Exp(dtheta),   b_t = b + db

(``dtheta`` a right, body-frame perturbation, as the poses of every back end). The pose's
(translation, rotation) right perturbation of :class:`~radar_odom.fusion.trajectory.Trajectory`
is ``(R^T dp, dtheta)`` to first order (:func:`pose_perturbation_jacobian`).

Notes
-----
Propagation over a piece ``dt`` of an IMU sample (specific force ``f``, rate ``w``; Sola 2017,
Eqs. 260 and 269 with the right attitude error), ``f' = f - b_a``, ``w' = w - b_g``,
``g = (0, 0, -g0)``:

    p <- p + v dt + (R f' + g) dt^2 / 2,   v <- v + (R f' + g) dt,   R <- R Exp(w' dt)

and the error-state Jacobian (:func:`imu_transition_jacobian`)

    dp' = dp + dv dt - R [f']_x dt^2/2 dtheta - R dt^2/2 db_a
    dv' = dv - R [f']_x dt dtheta - R dt db_a
    dtheta' = Exp(w' dt)^T dtheta - J_r(w' dt) dt db_g

with the continuous-time noise densities of :class:`~radar_odom.fusion.imu.ImuNoise` as
process noise (:func:`imu_process_noise`).

Radar measurement at the step's midpoint (the time of its estimate), with ``w_bar`` the
time-weighted mean gyroscope sample over the step and ``T_br = [[R_br, p_br], [0, 1]]``
(:func:`radar_measurement`):

    v_r = R_br^T (R^T v + (w_bar - b_g) x p_br),   omega_r = R_br^T (w_bar - b_g),

over the observed components only (variance below
:data:`~radar_odom.fusion.ekf.OBSERVED_VARIANCE_LIMIT`), with the gyroscope's white noise
averaged over the step (``n_g^2 / T_step``) added to the radar's covariance through the
Jacobian on ``w_bar``, and the stated IMU-radar clock offset's mismatch
(:func:`~radar_odom.fusion.imu.time_offset_covariance`), and the chi-square gate of :func:`~radar_odom.fusion.ekf.innovation_gate`;
a measurement that passes is applied with its covariance inflated by the configured robust
loss (:func:`robust_inflation`).
With a :class:`~radar_odom.fusion.base.VehicleModel`, the pseudo-measurement
``(R^T v)_y + D0 vx |vx| wz = 0`` (side slip as the tyres' cornering compliance gives it, the
statement loosened with the lateral acceleration, :func:`vehicle_statement`) and
``(R^T v)_z = 0`` (no vertical body velocity) follows each radar update.

Reset: after an update the error estimate is injected into the nominal state and the
covariance transformed with ``G = diag(I, I, J_r(dtheta_hat), I, I)`` (:func:`imu_reset_jacobian`).

References
----------
C. Doer and G. F. Trommer, "An EKF Based Approach to Radar Inertial Odometry", IEEE MFI 2020.
J. Sola, "Quaternion kinematics for the error-state Kalman filter", arXiv:1711.02508, 2017.
M. R. Karlgaard and H. Schaub, "Huber-based divided difference filtering", J. Guidance, Control,
and Dynamics 30(3), 2007.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.fusion.base import FusionConfig, PoseEstimate, RadarStep, VehicleModel, as_pose, register_backend
from radar_odom.fusion.ekf import GateResult, innovation_gate, observed_components
from radar_odom.fusion.imu import ImuMeasurements, ImuNoise, time_offset_covariance
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.motion import hat, so3_exp, so3_log, so3_right_jacobian

__all__ = [
    "ImuState",
    "ImuSegment",
    "RadarInertialEkf",
    "EkfImuBackend",
    "STATE_DIM",
    "so3_right_jacobian",
    "imu_segments",
    "imu_propagate",
    "imu_transition_jacobian",
    "imu_process_noise",
    "radar_measurement",
    "radar_measurement_jacobian",
    "radar_gyro_jacobian",
    "vehicle_measurement",
    "vehicle_measurement_jacobian",
    "vehicle_statement",
    "pose_perturbation_jacobian",
    "imu_reset_jacobian",
    "robust_inflation",
]

STATE_DIM = 15
"""Error state: position, velocity, attitude, accelerometer bias, gyroscope bias (3 each)."""
P_, V_, TH, BA, BG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
"""Blocks of the error state."""
_INITIAL_VELOCITY_INFLATION = 10.0
"""Factor on the first step's body-velocity covariance for the initial velocity: the same
radar estimate also updates the filter at the step's midpoint, so it must not count twice."""
_COVERAGE_TOLERANCE_S = 1e-9
"""Slack on the IMU's time coverage of a step [s] (rounding of boundary times)."""


@dataclass(frozen=True, eq=False)
class ImuState:
    """Nominal state of the radar-inertial filter (see the module notes)."""

    rotation: NDArray[np.float64]
    """(3, 3) body-to-world rotation ``R``."""
    position_m: NDArray[np.float64]
    """(3,) body position in the world frame [m]."""
    velocity_mps: NDArray[np.float64]
    """(3,) body velocity in the world frame [m/s]."""
    accel_bias_mps2: NDArray[np.float64]
    """(3,) accelerometer bias [m/s^2]."""
    gyro_bias_radps: NDArray[np.float64]
    """(3,) gyroscope bias [rad/s]."""

    @property
    def pose(self) -> NDArray[np.float64]:
        """(4, 4) body-to-world pose ``[[R, p], [0, 1]]`` (translation [m])."""
        out = np.eye(4)
        out[:3, :3] = self.rotation
        out[:3, 3] = self.position_m
        return out

    @property
    def biases(self) -> NDArray[np.float64]:
        """(6,) accelerometer [m/s^2] then gyroscope [rad/s] bias."""
        return np.concatenate([self.accel_bias_mps2, self.gyro_bias_radps])

    def retract(self, delta: ArrayLike) -> "ImuState":
        """The state ``self (+) delta`` of an error-state vector (module notes).

        Parameters
        ----------
        delta : (15,) array
            ``(dp [m], dv [m/s], dtheta [rad], db_a [m/s^2], db_g [rad/s])``.

        Returns
        -------
        ImuState
            ``(p + dp, v + dv, R Exp(dtheta), b_a + db_a, b_g + db_g)``.
        """
        d = np.asarray(delta, dtype=np.float64)
        return ImuState(
            self.rotation @ so3_exp(d[TH]), self.position_m + d[P_], self.velocity_mps + d[V_],
            self.accel_bias_mps2 + d[BA], self.gyro_bias_radps + d[BG],
        )

    def local(self, other: "ImuState") -> NDArray[np.float64]:
        """(15,) error state ``dx`` with ``self.retract(dx) == other`` (inverse of :meth:`retract`).

        Parameters
        ----------
        other : ImuState
            The state to reach.

        Returns
        -------
        (15,) array
            ``(p_o - p, v_o - v, Log(R^T R_o), b_a,o - b_a, b_g,o - b_g)``.
        """
        return np.concatenate([
            other.position_m - self.position_m,
            other.velocity_mps - self.velocity_mps,
            so3_log(self.rotation.T @ other.rotation),
            other.accel_bias_mps2 - self.accel_bias_mps2,
            other.gyro_bias_radps - self.gyro_bias_radps,
        ])


@dataclass(frozen=True)
class ImuSegment:
    """A piece of one IMU sample: its specific force and rate held for ``dt_s``."""

    accel_mps2: NDArray[np.float64]
    """(3,) specific force [m/s^2] (body frame)."""
    gyro_radps: NDArray[np.float64]
    """(3,) angular rate [rad/s] (body frame)."""
    dt_s: float
    """How long the sample holds within the interval [s]."""


def _check_coverage(imu: ImuMeasurements, t0_s: float, t1_s: float) -> NDArray[np.float64]:
    """End time of every sample [s]; DataFormatError when the samples do not cover ``[t0_s, t1_s]``."""
    ends = np.append(imu.times_s[1:], imu.times_s[-1] + imu.period_s)
    if t0_s < imu.times_s[0] - _COVERAGE_TOLERANCE_S or t1_s > ends[-1] + _COVERAGE_TOLERANCE_S:
        raise DataFormatError(
            f"ekf-imu: IMU covers [{imu.times_s[0]:.6f}, {ends[-1]:.6f}] s, expected it to cover "
            f"[{t0_s:.6f}, {t1_s:.6f}] s"
        )
    return ends


def imu_segments(imu: ImuMeasurements, t0_s: float, t1_s: float) -> list[ImuSegment]:
    """The IMU samples over ``[t0_s, t1_s]``, partial samples cut at the ends.

    Parameters
    ----------
    imu : ImuMeasurements
        Body-frame samples; sample ``i`` holds until the next (the last for one median period).
    t0_s, t1_s : float
        Interval [s], ``t1_s >= t0_s``.

    Returns
    -------
    list of ImuSegment
        In time order; their ``dt_s`` add up to ``t1_s - t0_s``.

    Raises
    ------
    DataFormatError
        If the samples do not cover ``[t0_s, t1_s]``.
    """
    ends = _check_coverage(imu, t0_s, t1_s)
    first = max(int(np.searchsorted(imu.times_s, t0_s, side="right")) - 1, 0)
    last = int(np.searchsorted(imu.times_s, t1_s, side="left"))
    out = []
    for i in range(first, max(last, first + 1)):
        dt = min(ends[i], t1_s) - max(imu.times_s[i], t0_s)
        if dt > 1e-12:
            out.append(ImuSegment(imu.accel_mps2[i], imu.gyro_radps[i], float(dt)))
    return out


def imu_propagate(state: ImuState, segment: ImuSegment, gravity_mps2: float) -> ImuState:
    """The nominal state after one IMU segment (module notes).

    Parameters
    ----------
    state : ImuState
        State at the segment's start.
    segment : ImuSegment
        Specific force [m/s^2], rate [rad/s] and duration [s].
    gravity_mps2 : float
        Magnitude of gravity along world -z [m/s^2].

    Returns
    -------
    ImuState
        State at the segment's end (biases unchanged).
    """
    dt = segment.dt_s
    acc = state.rotation @ (segment.accel_mps2 - state.accel_bias_mps2) + np.array([0.0, 0.0, -gravity_mps2])
    return ImuState(
        state.rotation @ so3_exp((segment.gyro_radps - state.gyro_bias_radps) * dt),
        state.position_m + state.velocity_mps * dt + acc * dt**2 / 2,
        state.velocity_mps + acc * dt,
        state.accel_bias_mps2,
        state.gyro_bias_radps,
    )


def imu_transition_jacobian(state: ImuState, segment: ImuSegment) -> NDArray[np.float64]:
    """(15, 15) error-state Jacobian ``F`` of :func:`imu_propagate` (module notes).

    Parameters
    ----------
    state : ImuState
        State at the segment's start (the linearisation point).
    segment : ImuSegment
        Specific force [m/s^2], rate [rad/s] and duration [s].

    Returns
    -------
    (15, 15) array
        ``d(dx') / d(dx)``.
    """
    dt = segment.dt_s
    r = state.rotation
    f = segment.accel_mps2 - state.accel_bias_mps2
    w_dt = (segment.gyro_radps - state.gyro_bias_radps) * dt
    out = np.eye(STATE_DIM)
    out[P_, V_] = np.eye(3) * dt
    out[P_, TH] = -r @ hat(f) * dt**2 / 2
    out[P_, BA] = -r * dt**2 / 2
    out[V_, TH] = -r @ hat(f) * dt
    out[V_, BA] = -r * dt
    out[TH, TH] = so3_exp(w_dt).T
    out[TH, BG] = -so3_right_jacobian(w_dt) * dt
    return out


def imu_process_noise(noise: ImuNoise, dt_s: float) -> NDArray[np.float64]:
    """(15, 15) process noise of one segment from the sensor's continuous-time densities.

    Parameters
    ----------
    noise : ImuNoise
        Noise densities [m/s^2/sqrt(Hz), rad/s/sqrt(Hz)] and bias random walks
        [m/s^3/sqrt(Hz), rad/s^2/sqrt(Hz)].
    dt_s : float
        Segment length [s].

    Returns
    -------
    (15, 15) array
        White acceleration noise integrated into position and velocity
        (``n_a^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]``; isotropic, so the same in every frame),
        ``n_g^2 dt`` on the attitude and the random walks ``rw^2 dt`` on the biases.
    """
    dt = dt_s
    qa, qg = noise.accel_noise_density**2, noise.gyro_noise_density**2
    out = np.zeros((STATE_DIM, STATE_DIM))
    i3 = np.eye(3)
    out[P_, P_] = qa * dt**3 / 3 * i3
    out[P_, V_] = out[V_, P_] = qa * dt**2 / 2 * i3
    out[V_, V_] = qa * dt * i3
    out[TH, TH] = qg * dt * i3
    out[BA, BA] = noise.accel_bias_random_walk**2 * dt * i3
    out[BG, BG] = noise.gyro_bias_random_walk**2 * dt * i3
    return out


def radar_measurement(state: ImuState, gyro_mean_radps: ArrayLike, extrinsics: ArrayLike) -> NDArray[np.float64]:
    """(6,) the radar twist ``(v_r, omega_r)`` the state predicts (module notes).

    Parameters
    ----------
    state : ImuState
        State at the radar step's midpoint.
    gyro_mean_radps : (3,) array
        Time-weighted mean gyroscope sample over the step [rad/s].
    extrinsics : (4, 4) array
        Radar pose in the body frame ``T_br``.

    Returns
    -------
    (6,) array
        ``R_br^T (R^T v + (w_bar - b_g) x p_br)`` [m/s] and ``R_br^T (w_bar - b_g)`` [rad/s].
    """
    t_br = np.asarray(extrinsics, dtype=np.float64)
    r_br, p_br = t_br[:3, :3], t_br[:3, 3]
    omega = np.asarray(gyro_mean_radps, dtype=np.float64) - state.gyro_bias_radps
    v_body = state.rotation.T @ state.velocity_mps
    return np.concatenate([r_br.T @ (v_body + np.cross(omega, p_br)), r_br.T @ omega])


def radar_measurement_jacobian(
    state: ImuState, gyro_mean_radps: ArrayLike, extrinsics: ArrayLike
) -> NDArray[np.float64]:
    """(6, 15) Jacobian of :func:`radar_measurement` with respect to the error state.

    Parameters
    ----------
    state : ImuState
        Linearisation point.
    gyro_mean_radps : (3,) array
        Mean gyroscope sample over the step [rad/s] (enters only through ``b_g``'s block).
    extrinsics : (4, 4) array
        ``T_br``.

    Returns
    -------
    (6, 15) array
        ``d v_r / d(dv, dtheta, db_g) = R_br^T (R^T, [R^T v]_x, [p_br]_x)`` and
        ``d omega_r / d db_g = -R_br^T``; zero elsewhere.
    """
    t_br = np.asarray(extrinsics, dtype=np.float64)
    r_br, p_br = t_br[:3, :3], t_br[:3, 3]
    out = np.zeros((6, STATE_DIM))
    out[:3, V_] = r_br.T @ state.rotation.T
    out[:3, TH] = r_br.T @ hat(state.rotation.T @ state.velocity_mps)
    out[:3, BG] = r_br.T @ hat(p_br)
    out[3:, BG] = -r_br.T
    return out


def radar_gyro_jacobian(extrinsics: ArrayLike) -> NDArray[np.float64]:
    """(6, 3) Jacobian of :func:`radar_measurement` with respect to the mean gyroscope sample.

    Parameters
    ----------
    extrinsics : (4, 4) array
        ``T_br``.

    Returns
    -------
    (6, 3) array
        ``(-R_br^T [p_br]_x, R_br^T)``: maps the gyroscope noise into the predicted radar twist.
    """
    t_br = np.asarray(extrinsics, dtype=np.float64)
    r_br, p_br = t_br[:3, :3], t_br[:3, 3]
    return np.vstack([-r_br.T @ hat(p_br), r_br.T])


def vehicle_measurement(state: ImuState) -> NDArray[np.float64]:
    """(2,) lateral and vertical body velocity ``(R^T v)_{y,z}`` [m/s] (zero for a car's rear axle).

    Parameters
    ----------
    state : ImuState
        The state.

    Returns
    -------
    (2,) array
        Components y and z of the body-frame velocity [m/s].
    """
    return (state.rotation.T @ state.velocity_mps)[1:]


def vehicle_measurement_jacobian(state: ImuState) -> NDArray[np.float64]:
    """(2, 15) Jacobian of :func:`vehicle_measurement`: rows y, z of ``(R^T, [R^T v]_x)`` on ``(dv, dtheta)``.

    Parameters
    ----------
    state : ImuState
        Linearisation point.

    Returns
    -------
    (2, 15) array
    """
    return _body_velocity_jacobian(state)[1:]


def _body_velocity_jacobian(state: ImuState) -> NDArray[np.float64]:
    """(3, 15) Jacobian of the body-frame velocity ``R^T v``: ``(R^T, [R^T v]_x)`` on ``(dv, dtheta)``."""
    out = np.zeros((3, STATE_DIM))
    out[:, V_] = state.rotation.T
    out[:, TH] = hat(state.rotation.T @ state.velocity_mps)
    return out


def vehicle_statement(
    state: ImuState, vehicle: VehicleModel, gyro_mean_radps: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The vehicle model's pseudo-measurement at a state: innovation, Jacobian and noise.

    The statements are ``h(x) = ((R^T v)_y + c wz, (R^T v)_z) = 0`` with ``c = D0 vx^2``
    (:meth:`~radar_odom.fusion.base.VehicleModel.lateral`, ``vx = (R^T v)_x``) and
    ``wz = gyro_z - b_gz``, the gyroscope's yaw rate over the step less the state's bias.

    Parameters
    ----------
    state : ImuState
        Linearisation point.
    vehicle : VehicleModel
        The statements and their standard deviations.
    gyro_mean_radps : (3,) array
        Mean gyroscope reading over the step [rad/s] (required: in a turn the statement
        depends on it).

    Returns
    -------
    innovation : (2,) array
        ``-h(x)`` [m/s].
    jacobian : (2, 15) array
        ``dh/d(error state)``, except that the gyroscope bias's column is zero: ``wz`` is
        held at the state's bias (see the comment in the code).
    noise : (2, 2) array
        Diagonal covariance [m^2/s^2]: the turn-loosened lateral and the vertical statement.
    """
    v_body = state.rotation.T @ state.velocity_mps
    gyro = np.asarray(gyro_mean_radps, dtype=np.float64)
    if gyro.shape != (3,):
        raise DataFormatError(f"vehicle_statement: expected a (3,) mean gyroscope reading [rad/s], got shape {gyro.shape}")
    wz = float(gyro[2] - state.biases[5])
    c, lateral_std = vehicle.lateral(v_body[0], wz)
    full = _body_velocity_jacobian(state)
    h = full[1:].copy()
    # d(c wz): c = D0 vx |vx| moves with vx (row x of R^T v). The yaw rate is taken as given,
    # not as a measurement of the gyroscope bias: an error of the compliance D0 (stated
    # +-50 %) makes the statement wrong by dD vx^2 wz for as long as a turn lasts, exactly as
    # a bias error would, and a filter that took it as white noise on the bias would average
    # it into the bias (gtsam-imu's vehicle factor also holds wz fixed).
    h[0] += 2 * vehicle.slip_compliance_rad_per_mps2 * abs(v_body[0]) * wz * full[0]
    innovation = -np.array([v_body[1] + c * wz, v_body[2]])
    return innovation, h, np.diag([lateral_std**2, vehicle.vertical_std_mps**2])


def pose_perturbation_jacobian(state: ImuState) -> NDArray[np.float64]:
    """(6, 15) map from the error state to the pose's right perturbation (translation, rotation).

    Parameters
    ----------
    state : ImuState
        Linearisation point.

    Returns
    -------
    (6, 15) array
        ``(R^T dp, dtheta)``: ``Log(T^-1 T_t)`` to first order, so that the pose covariance
        of :class:`~radar_odom.fusion.trajectory.Trajectory` is ``M P M^T``.
    """
    out = np.zeros((6, STATE_DIM))
    out[:3, P_] = state.rotation.T
    out[3:, TH] = np.eye(3)
    return out


def imu_reset_jacobian(delta: ArrayLike) -> NDArray[np.float64]:
    """(15, 15) Jacobian ``G`` of the error reset after injecting ``delta`` into the nominal state.

    Parameters
    ----------
    delta : (15,) array
        Injected error estimate ``dx_hat``.

    Returns
    -------
    (15, 15) array
        Identity but for the attitude block ``J_r(dtheta_hat)``: the new error is ``G`` times
        (old error - ``dx_hat``) to first order (``Exp(a + e) ~= Exp(a) Exp(J_r(a) e)``).
    """
    out = np.eye(STATE_DIM)
    out[TH, TH] = so3_right_jacobian(np.asarray(delta, dtype=np.float64)[TH])
    return out


def robust_inflation(nis: float, robust: str, robust_k: float) -> float:
    """Factor ``>= 1`` on a measurement's covariance from its normalised innovation: a robust loss in a filter.

    Parameters
    ----------
    nis : float
        Normalised innovation squared ``y^T S^-1 y`` of the measurement.
    robust : {"none", "huber", "cauchy"}
        The loss (:attr:`~radar_odom.fusion.base.FusionConfig.robust`).
    robust_k : float
        Its tuning constant ``k`` [standard deviations], > 0.

    Returns
    -------
    float
        With ``d = sqrt(nis)``: 1 for ``"none"``; ``max(1, d / k)`` for Huber and
        ``1 + (d / k)^2`` for Cauchy.

    Raises
    ------
    ConfigError
        If ``robust`` is unknown, ``robust_k`` is not positive or ``nis`` is negative or not finite.

    Notes
    -----
    Iteratively reweighted least squares weighs a residual ``d`` (in standard deviations) by
    ``w(d) = rho'(d) / d``: ``min(1, k / d)`` for Huber, ``1 / (1 + (d / k)^2)`` for Cauchy.
    Dividing the measurement's weight by ``1 / w`` is multiplying its covariance by ``1 / w``;
    the filter evaluates ``d`` once, on the innovation against its predicted covariance
    (the graph back ends evaluate it on the residual at their solution), the Huber-based
    Kalman update of Karlgaard and Schaub (2007).
    """
    if robust not in ("none", "huber", "cauchy"):
        raise ConfigError(f"robust_inflation: expected robust 'none', 'huber' or 'cauchy', got {robust!r}")
    if not (math.isfinite(robust_k) and robust_k > 0):
        raise ConfigError(f"robust_inflation: expected a positive finite robust_k, got {robust_k!r}")
    if not (math.isfinite(nis) and nis >= 0):
        raise ConfigError(f"robust_inflation: expected a finite non-negative NIS, got {nis!r}")
    ratio = math.sqrt(nis) / robust_k
    if robust == "huber":
        return max(1.0, ratio)
    if robust == "cauchy":
        return 1.0 + ratio**2
    return 1.0


class RadarInertialEkf:
    """The error-state filter: IMU prediction, radar and vehicle updates (module notes).

    Parameters
    ----------
    state : ImuState
        Initial nominal state.
    covariance : (15, 15) array
        Its error-state covariance.
    noise : ImuNoise
        The IMU's noise model (process noise).
    gravity_mps2 : float
        Magnitude of gravity along world -z [m/s^2].

    Raises
    ------
    ConfigError
        If ``covariance`` is not a finite symmetric (15, 15) array.
    """

    def __init__(self, state: ImuState, covariance: ArrayLike, noise: ImuNoise, gravity_mps2: float) -> None:
        p = np.array(covariance, dtype=np.float64)
        if p.shape != (STATE_DIM, STATE_DIM) or not np.all(np.isfinite(p)) or not np.allclose(p, p.T):
            raise ConfigError(f"RadarInertialEkf.covariance: expected a finite symmetric (15, 15) array, got shape {p.shape}")
        self.state = state
        self.covariance = p
        self.noise = noise
        self.gravity_mps2 = float(gravity_mps2)

    @property
    def pose_covariance(self) -> NDArray[np.float64]:
        """(6, 6) covariance of the pose's right perturbation (translation [m^2], rotation [rad^2])."""
        m = pose_perturbation_jacobian(self.state)
        c = m @ self.covariance @ m.T
        return (c + c.T) / 2

    def propagate(self, segments: list[ImuSegment]) -> None:
        """Integrate the IMU segments: nominal state and ``P <- F P F^T + Q`` per segment.

        Parameters
        ----------
        segments : list of ImuSegment
            Consecutive IMU pieces (from :func:`imu_segments`).
        """
        p = self.covariance
        for seg in segments:
            f = imu_transition_jacobian(self.state, seg)
            p = f @ p @ f.T + imu_process_noise(self.noise, seg.dt_s)
            self.state = imu_propagate(self.state, seg, self.gravity_mps2)
        self.covariance = (p + p.T) / 2

    def _correct(self, y: NDArray[np.float64], h: NDArray[np.float64], r: NDArray[np.float64]) -> None:
        """Kalman update (Joseph form), injection of the error and covariance reset."""
        p = self.covariance
        s = h @ p @ h.T + r
        k = np.linalg.solve(s, h @ p).T  # K = P H^T S^-1 (S symmetric)
        dx = k @ y
        ikh = np.eye(STATE_DIM) - k @ h
        p = ikh @ p @ ikh.T + k @ r @ k.T
        g = imu_reset_jacobian(dx)
        self.state = self.state.retract(dx)
        p = g @ p @ g.T
        self.covariance = (p + p.T) / 2

    def update_radar(
        self,
        twist: ArrayLike,
        covariance: ArrayLike,
        gyro_mean_radps: ArrayLike,
        gyro_mean_variance: float,
        extrinsics: ArrayLike,
        gate_probability: float | None,
        robust: str = "none",
        robust_k: float = 1.345,
    ) -> GateResult:
        """Correct with the radar's own twist over its observed components, if it passes the gate.

        A measurement that passes is applied with its covariance times
        :func:`robust_inflation` of its normalised innovation: the filter's form of the
        graph back ends' robust loss, so that one heavy-tailed radar error does not turn into
        a lasting attitude or bias error.

        Parameters
        ----------
        twist : (6,) array
            Radar-frame twist (v [m/s], omega [rad/s]).
        covariance : (6, 6) array
            Its covariance; components with variance >= 1e4 are left out.
        gyro_mean_radps : (3,) array
            Mean gyroscope sample over the radar step [rad/s].
        gyro_mean_variance : float
            Variance of that mean's white noise per axis [(rad/s)^2] (``n_g^2 / T_step``).
        extrinsics : (4, 4) array
            Radar pose in the body frame ``T_br``.
        gate_probability : float or None
            Chi-square gate probability; None accepts every measurement.
        robust : {"none", "huber", "cauchy"}
            Robust loss (:attr:`~radar_odom.fusion.base.FusionConfig.robust`).
        robust_k : float
            Its tuning constant in standard deviations of the innovation.

        Returns
        -------
        GateResult
            The gate's verdict; the state is unchanged unless ``accepted``.
        """
        obs = observed_components(covariance)
        z = np.asarray(twist, dtype=np.float64)[obs]
        gj = radar_gyro_jacobian(extrinsics)[obs]
        r = np.asarray(covariance, dtype=np.float64)[np.ix_(obs, obs)] + gyro_mean_variance * gj @ gj.T
        h = radar_measurement_jacobian(self.state, gyro_mean_radps, extrinsics)[obs]
        y = z - radar_measurement(self.state, gyro_mean_radps, extrinsics)[obs]
        gate = innovation_gate(y, h @ self.covariance @ h.T + r, gate_probability)
        if gate.accepted:
            self._correct(y, h, r * robust_inflation(gate.nis, robust, robust_k))
        return gate

    def update_vehicle(self, vehicle: VehicleModel, gyro_mean_radps: ArrayLike) -> None:
        """Correct with the pseudo-measurements of a wheeled vehicle: ``(R^T v)_y + c wz = 0``
        (lateral, :meth:`VehicleModel.lateral`) and ``(R^T v)_z = 0`` (vertical).

        Parameters
        ----------
        vehicle : VehicleModel
            Gives the lateral statement and ``vertical_std_mps`` [m/s].
        gyro_mean_radps : (3,) array
            Mean gyroscope reading over the step [rad/s]; the yaw rate ``wz`` is its z
            component less the estimated bias.
        """
        y, h, r = vehicle_statement(self.state, vehicle, gyro_mean_radps)
        self._correct(y, h, r)


@register_backend("ekf-imu")
class EkfImuBackend:
    """Radar-inertial error-state EKF as a fusion back end (module notes).

    Per step: propagate with the IMU to the step's midpoint; for a measured step, update with
    the radar's own twist (gated) and, with ``config.vehicle``, the vehicle pseudo-measurement;
    propagate to the step's end. A bridged step (no valid radar estimate) is propagated by the
    IMU only. The first step sets the initial velocity from its body twist (covariance times
    :data:`_INITIAL_VELOCITY_INFLATION` plus the motion prior's growth over half the step:
    the same estimate updates the filter again at its midpoint).

    Parameters
    ----------
    initial_pose : (4, 4) array, optional
        Body pose at the first boundary; identity when None. Prior standard deviation
        ``config.initial_pose_std`` on its translation [m] and rotation [rad].
    config : FusionConfig, optional
        ``initial_pose_std``, ``gate_probability``, ``robust``, ``robust_k``, ``vehicle`` and
        ``twist_psd`` are used.
    imu : ImuMeasurements
        Body-frame IMU samples covering every step; the bias priors are zero with
        ``imu.noise.*_bias_prior_std``.
    gate : bool
        Apply the innovation gate (default); False applies every radar step (for comparisons).

    Raises
    ------
    ConfigError
        If ``imu`` is not :class:`~radar_odom.fusion.imu.ImuMeasurements` or ``initial_pose``
        is not a rigid transform.
    """

    name: ClassVar[str]
    """Registered name, ``"ekf-imu"``."""
    modes: ClassVar[tuple[str, ...]] = ("online",)
    """A filter: its poses are online estimates."""
    needs_imu: ClassVar[bool] = True

    def __init__(
        self,
        initial_pose: ArrayLike | None = None,
        config: FusionConfig | None = None,
        imu: ImuMeasurements | None = None,
        gate: bool = True,
    ) -> None:
        if not isinstance(imu, ImuMeasurements):
            raise ConfigError(f"ekf-imu: expected imu=ImuMeasurements, got {type(imu).__name__}")
        self.config = config or FusionConfig()
        self.imu = imu
        self.gate_probability = self.config.gate_probability if gate else None
        """The innovation gate's probability; None when the gate is off."""
        self._pose0 = as_pose("initial_pose", initial_pose)
        self.filter: RadarInertialEkf | None = None
        """The filter, created by the first step (which gives the initial velocity)."""
        self.rejected_steps: list[int] = []
        """Indices (0-based, in the order fed to :meth:`add`) of the measured steps whose radar
        twist the innovation gate rejected."""
        self.gates: list[GateResult | None] = []
        """Per step, the gate's verdict on the radar update (None for a bridged step)."""
        self._times: list[float] = []
        self._poses: list[NDArray[np.float64]] = [self._pose0]
        self._covs: list[NDArray[np.float64]] = [self.config.initial_pose_std**2 * np.eye(6)]
        self._biases: list[NDArray[np.float64]] = [np.zeros(6)]
        self._bridged = [False]

    def _start(self, step: RadarStep) -> RadarInertialEkf:
        r0 = self._pose0[:3, :3]
        state = ImuState(r0, self._pose0[:3, 3].copy(), r0 @ step.twist[:3], np.zeros(3), np.zeros(3))
        # The sensor's scale and misalignment errors folded into the bias prior and random
        # walk, as gtsam-imu does (its clock offset widens each radar update instead).
        nz = self.imu.noise.covering(self.config.dynamics, self.imu.gravity_mps2)
        cov_v = _INITIAL_VELOCITY_INFLATION * step.covariance[:3, :3] + np.diag(self.config.twist_psd[:3]) * step.dt_s / 2
        p = np.zeros((STATE_DIM, STATE_DIM))
        p[P_, P_] = p[TH, TH] = self.config.initial_pose_std**2 * np.eye(3)
        p[V_, V_] = r0 @ cov_v @ r0.T
        p[BA, BA] = nz.accel_bias_prior_std**2 * np.eye(3)
        p[BG, BG] = nz.gyro_bias_prior_std**2 * np.eye(3)
        return RadarInertialEkf(state, (p + p.T) / 2, nz, self.imu.gravity_mps2)

    def add(self, step: RadarStep) -> PoseEstimate:
        """One filter cycle for the interval.

        Parameters
        ----------
        step : RadarStep
            The next interval; a measured step's ``radar_twist`` [m/s, rad/s],
            ``radar_covariance`` and ``extrinsics`` update the filter at its midpoint.

        Returns
        -------
        PoseEstimate
            The pose at ``step.t_end_s`` with its (6, 6) covariance (translation, rotation).

        Raises
        ------
        DataFormatError
            If the IMU samples do not cover the interval.
        """
        _check_coverage(self.imu, step.t_start_s, step.t_end_s)
        t_mid = (step.t_start_s + step.t_end_s) / 2
        first, second = imu_segments(self.imu, step.t_start_s, t_mid), imu_segments(self.imu, t_mid, step.t_end_s)
        if self.filter is None:
            self._times.append(step.t_start_s)
            self.filter = self._start(step)
        ekf = self.filter
        ekf.propagate(first)
        gate = None
        if step.measured and step.radar_twist is not None and step.radar_covariance is not None:
            segs = first + second
            gyro_mean = sum(s.gyro_radps * s.dt_s for s in segs) / step.dt_s
            extrinsics = np.eye(4) if step.extrinsics is None else step.extrinsics
            rot = ekf.state.rotation
            clock = time_offset_covariance(
                self.imu, step.t_start_s, step.t_end_s, rot, rot.T @ ekf.state.velocity_mps, extrinsics,
                self.imu.noise.time_offset_std_s,
            )
            gate = ekf.update_radar(
                step.radar_twist, np.asarray(step.radar_covariance, dtype=np.float64) + clock, gyro_mean,
                ekf.noise.gyro_noise_density**2 / step.dt_s, extrinsics, self.gate_probability,
                self.config.robust, self.config.robust_k,
            )
            if gate.rejected:
                self.rejected_steps.append(len(self.gates))
            if self.config.vehicle is not None:
                ekf.update_vehicle(self.config.vehicle, gyro_mean)
        self.gates.append(gate)
        ekf.propagate(second)
        self._times.append(step.t_end_s)
        self._poses.append(ekf.state.pose)
        self._covs.append(ekf.pose_covariance)
        self._biases.append(ekf.state.biases)
        self._bridged.append(not step.measured)
        return PoseEstimate(step.t_end_s, self._poses[-1].copy(), self._covs[-1].copy(), not step.measured)

    def trajectory(self) -> Trajectory:
        """The online poses at the boundaries with their covariances.

        Returns
        -------
        Trajectory
            ``n_steps + 1`` poses with (6, 6) covariances of their right perturbations.
        """
        times = self._times or [0.0]
        return Trajectory(np.array(times), np.array(self._poses), np.array(self._covs), self.name, np.array(self._bridged))

    def biases(self) -> NDArray[np.float64]:
        """(N, 6) online (accelerometer, gyroscope) bias estimates at each boundary.

        Returns
        -------
        (N, 6) array
            Accelerometer [m/s^2] then gyroscope [rad/s] bias; the first row is the zero prior.
        """
        return np.array(self._biases)

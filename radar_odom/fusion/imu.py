"""Simulated IMU and radar-inertial odometry with GTSAM's combined IMU preintegration.

The IMU sits in the vehicle body frame. Its sample ``i`` holds over ``[t_i, t_{i+1})``:
gyroscope ``omega_i`` and accelerometer specific force ``f_i = R_i^T (a_i - g)`` with
``g = (0, 0, -g0)`` in the world frame, plus bias random walk and white noise.

Graph (``gtsam-imu``)
---------------------
Per boundary ``k``: pose ``X_k``, world velocity ``V_k``, bias ``B_k``. Priors on ``X_0``,
``V_0`` (from the first twist) and ``B_0``; a ``CombinedImuFactor`` per interval from the
preintegrated samples; per valid radar step the radar between factor of
:mod:`radar_odom.fusion.graph` and body-velocity CustomFactors on ``(X_k, V_k)`` and
``(X_{k+1}, V_{k+1})`` (the interval's twist is taken at both ends, each with twice the
covariance). The radar velocity feeds the between factor too, so the velocity factors'
covariance is doubled again to keep the double use from overclaiming. An interval without a valid estimate is bridged by the IMU
factor alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.fusion.base import FusionConfig, PoseEstimate, RadarStep, as_pose, register_backend
from radar_odom.fusion.graph import (
    X,
    body_velocity_factor,
    optimize_or_raise,
    pose_prior,
    radar_between_factor,
    to_gtsam_covariance,
    to_gtsam_twist,
)
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.motion import PiecewiseTwistTrajectory, so3_log

__all__ = ["ImuNoise", "ImuMeasurements", "simulate_imu", "preintegrate", "GraphImu"]

STANDARD_GRAVITY_MPS2 = 9.81
"""Magnitude of gravity [m/s^2]; the world z axis points up."""
_INTEGRATION_VARIANCE = 1e-10
"""Integration uncertainty of the preintegration [m^2]."""
_VELOCITY_PRIOR_STD_MPS = 0.5
"""Extra standard deviation on the initial velocity prior [m/s]."""
_DOUBLE_USE_INFLATION = 2.0
"""Covariance factor of the body-velocity factor (the radar velocity also enters the between factor)."""


def V(k: int) -> int:
    """Key of the world velocity at boundary ``k``.

    Parameters
    ----------
    k : int
        Boundary index.

    Returns
    -------
    int
        GTSAM key ``symbol('v', k)``.
    """
    return int(gtsam.symbol("v", k))


def Bk(k: int) -> int:
    """Key of the IMU bias at boundary ``k``.

    Parameters
    ----------
    k : int
        Boundary index.

    Returns
    -------
    int
        GTSAM key ``symbol('b', k)``.
    """
    return int(gtsam.symbol("b", k))


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise model (as in Kalibr / GTSAM).

    Raises
    ------
    ConfigError
        If a field is not a finite positive number.
    """

    accel_noise_density: float = 2e-3
    """Accelerometer white noise density [m/s^2/sqrt(Hz)]."""
    gyro_noise_density: float = 2e-4
    """Gyroscope white noise density [rad/s/sqrt(Hz)]."""
    accel_bias_random_walk: float = 1e-4
    """Accelerometer bias random walk [m/s^3/sqrt(Hz)]."""
    gyro_bias_random_walk: float = 1e-5
    """Gyroscope bias random walk [rad/s^2/sqrt(Hz)]."""
    accel_bias_prior_std: float = 0.05
    """Standard deviation of the initial accelerometer bias [m/s^2]."""
    gyro_bias_prior_std: float = 1e-3
    """Standard deviation of the initial gyroscope bias [rad/s]."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"ImuNoise.{name}: expected a finite positive number, got {value!r}")


@dataclass(frozen=True, eq=False)
class ImuMeasurements:
    """Body-frame IMU samples, each held constant until the next one.

    The arrays are stored read-only.

    Raises
    ------
    DataFormatError
        If there are fewer than two strictly increasing times or the samples are not (M, 3).
    """

    times_s: NDArray[np.float64]
    """(M,) strictly increasing sample times [s]."""
    accel_mps2: NDArray[np.float64]
    """(M, 3) specific force [m/s^2]."""
    gyro_radps: NDArray[np.float64]
    """(M, 3) angular velocity [rad/s]."""
    noise: ImuNoise = field(default_factory=ImuNoise)
    """Noise model of the sensor."""
    gravity_mps2: float = STANDARD_GRAVITY_MPS2
    """Magnitude of gravity, along world -z [m/s^2]."""
    true_bias: NDArray[np.float64] | None = None
    """(M, 6) simulated biases (accelerometer, gyroscope), for diagnostics; None for real data."""

    def __post_init__(self) -> None:
        t = np.array(self.times_s, dtype=np.float64)
        acc = np.array(self.accel_mps2, dtype=np.float64)
        gyr = np.array(self.gyro_radps, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise DataFormatError(f"ImuMeasurements.times_s: expected >= 2 increasing times, got shape {t.shape}")
        if acc.shape != (t.size, 3) or gyr.shape != (t.size, 3):
            raise DataFormatError(
                f"ImuMeasurements: expected accel and gyro of shape ({t.size}, 3), got {acc.shape}, {gyr.shape}"
            )
        arrays = [t, acc, gyr]
        if self.true_bias is not None:
            bias = np.array(self.true_bias, dtype=np.float64)
            arrays.append(bias)
            object.__setattr__(self, "true_bias", bias)
        for arr in arrays:
            arr.setflags(write=False)
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "accel_mps2", acc)
        object.__setattr__(self, "gyro_radps", gyr)

    @property
    def period_s(self) -> float:
        """Median sample period [s] (the last sample is held this long)."""
        return float(np.median(np.diff(self.times_s)))


def simulate_imu(
    truth: PiecewiseTwistTrajectory,
    rate_hz: float,
    t_start_s: float,
    t_end_s: float,
    rng: np.random.Generator,
    noise: ImuNoise | None = None,
    initial_bias: ArrayLike | None = None,
    gravity_mps2: float = STANDARD_GRAVITY_MPS2,
) -> ImuMeasurements:
    """Simulate a body-frame IMU along a ground-truth body trajectory.

    Parameters
    ----------
    truth : body trajectory (poses and piecewise-constant body twists).
    rate_hz : sample rate, 100-400 Hz typically [Hz].
    t_start_s, t_end_s : time span to cover [s].
    rng : seeded generator.
    noise : sensor noise model; defaults when None.
    initial_bias : (6,) accelerometer then gyroscope bias at ``t_start_s``; zero when None.
    gravity_mps2 : magnitude of gravity along world -z [m/s^2].

    Returns
    -------
    ImuMeasurements
        Samples at ``t_start_s + i / rate_hz`` covering ``[t_start_s, t_end_s]``, with the
        simulated biases in ``true_bias``.

    Raises
    ------
    ConfigError
        If ``rate_hz`` is not positive, ``t_end_s <= t_start_s``, or ``initial_bias`` is not (6,).

    Notes
    -----
    For sample ``i`` over ``[t_i, t_{i+1}]`` (``dt = 1 / rate``):
    ``omega_i = Log(R_i^T R_{i+1}) / dt`` and ``a_i = (v_w(t_{i+1}) - v_w(t_i)) / dt`` with
    ``v_w = R v_body``, ``f_i = R_i^T (a_i - g)``; so that noiseless samples integrated the
    way GTSAM does reproduce the rotation and velocity at the sample times. Measurements are
    ``f_i + b_a + n_a`` and ``omega_i + b_g + n_g`` with ``n ~ N(0, density^2 / dt)`` and the
    biases performing a random walk of variance ``rw^2 dt`` per sample.
    """
    noise = noise or ImuNoise()
    if not (rate_hz > 0 and t_end_s > t_start_s):
        raise ConfigError(f"simulate_imu: expected rate_hz > 0 and t_end_s > t_start_s, got {rate_hz}, {t_start_s}, {t_end_s}")
    dt = 1.0 / rate_hz
    n = int(np.ceil((t_end_s - t_start_s) / dt - 1e-9))
    t = t_start_s + np.arange(n + 1) * dt
    poses = truth.poses(t)
    v_world = np.einsum("nij,nj->ni", poses[:, :3, :3], truth.twist_at(t)[:, :3])
    g = np.array([0.0, 0.0, -gravity_mps2])
    rot = poses[:, :3, :3]
    gyro = np.array([so3_log(rot[i].T @ rot[i + 1]) / dt for i in range(n)])
    accel_world = np.diff(v_world, axis=0) / dt
    accel = np.einsum("nji,nj->ni", rot[:-1], accel_world - g)
    bias0 = np.zeros(6) if initial_bias is None else np.array(initial_bias, dtype=np.float64)
    if bias0.shape != (6,):
        raise ConfigError(f"simulate_imu: initial_bias must have shape (6,), got {bias0.shape}")
    rw = np.array([noise.accel_bias_random_walk] * 3 + [noise.gyro_bias_random_walk] * 3)
    steps = rng.standard_normal((n, 6)) * rw * np.sqrt(dt)
    bias = bias0 + np.vstack([np.zeros((1, 6)), np.cumsum(steps[:-1], axis=0)])
    white = rng.standard_normal((n, 6)) * np.array(
        [noise.accel_noise_density] * 3 + [noise.gyro_noise_density] * 3
    ) / np.sqrt(dt)
    return ImuMeasurements(
        t[:-1], accel + bias[:, :3] + white[:, :3], gyro + bias[:, 3:] + white[:, 3:], noise, gravity_mps2, bias
    )


def preintegration_params(imu: ImuMeasurements) -> gtsam.PreintegrationCombinedParams:
    """GTSAM combined preintegration parameters from the sensor's noise model (z up).

    Parameters
    ----------
    imu : ImuMeasurements
        Gives the gravity magnitude [m/s^2] and the noise densities and bias random walks.

    Returns
    -------
    gtsam.PreintegrationCombinedParams
        Covariances are the densities squared (continuous time).
    """
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(imu.gravity_mps2)
    nz = imu.noise
    p.setAccelerometerCovariance(nz.accel_noise_density**2 * np.eye(3))
    p.setGyroscopeCovariance(nz.gyro_noise_density**2 * np.eye(3))
    p.setIntegrationCovariance(_INTEGRATION_VARIANCE * np.eye(3))
    p.setBiasAccCovariance(nz.accel_bias_random_walk**2 * np.eye(3))
    p.setBiasOmegaCovariance(nz.gyro_bias_random_walk**2 * np.eye(3))
    return p


def preintegrate(
    imu: ImuMeasurements,
    t0_s: float,
    t1_s: float,
    params: gtsam.PreintegrationCombinedParams,
    bias: gtsam.imuBias.ConstantBias | None = None,
) -> gtsam.PreintegratedCombinedMeasurements:
    """Preintegrate the samples overlapping ``[t0_s, t1_s]`` (partial samples weighted by overlap).

    Parameters
    ----------
    imu : ImuMeasurements
        Body-frame samples; sample i holds until the next (the last for one median period).
    t0_s, t1_s : float
        Interval to integrate over [s].
    params : gtsam.PreintegrationCombinedParams
        From :func:`preintegration_params`.
    bias : gtsam.imuBias.ConstantBias, optional
        Bias to preintegrate with; zero when None.

    Returns
    -------
    gtsam.PreintegratedCombinedMeasurements

    Raises
    ------
    DataFormatError
        If the samples do not cover ``[t0_s, t1_s]``.
    """
    ends = np.append(imu.times_s[1:], imu.times_s[-1] + imu.period_s)
    if t0_s < imu.times_s[0] - 1e-9 or t1_s > ends[-1] + 1e-9:
        raise DataFormatError(
            f"IMU covers [{imu.times_s[0]:.6f}, {ends[-1]:.6f}] s, expected it to cover [{t0_s:.6f}, {t1_s:.6f}] s"
        )
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias or gtsam.imuBias.ConstantBias())
    first = max(int(np.searchsorted(imu.times_s, t0_s, side="right")) - 1, 0)
    last = int(np.searchsorted(imu.times_s, t1_s, side="left"))
    for i in range(first, last):
        dt = min(ends[i], t1_s) - max(imu.times_s[i], t0_s)
        if dt > 1e-12:
            pim.integrateMeasurement(imu.accel_mps2[i], imu.gyro_radps[i], dt)
    return pim


@register_backend("gtsam-imu")
class GraphImu:
    """Radar-inertial odometry: batch Levenberg-Marquardt over poses, velocities and biases.

    Parameters
    ----------
    initial_pose : (4, 4) body pose at the first boundary; identity when None.
    config : FusionConfig.
    imu : body-frame IMU samples covering all boundaries.
    covariances : compute per-pose marginal covariances (left None when GTSAM reports the
        system as too ill-conditioned for Marginals, as on long runs with tiny bias random walks).

    Raises
    ------
    ConfigError
        If ``imu`` is not :class:`ImuMeasurements` or ``initial_pose`` is not a rigid transform.
    """

    name: ClassVar[str]
    """Registered name, ``"gtsam-imu"``."""
    modes: ClassVar[tuple[str, ...]] = ("smoothed",)
    needs_imu: ClassVar[bool] = True

    def __init__(
        self,
        initial_pose: ArrayLike | None = None,
        config: FusionConfig | None = None,
        imu: ImuMeasurements | None = None,
        covariances: bool = True,
    ) -> None:
        if not isinstance(imu, ImuMeasurements):
            raise ConfigError(f"gtsam-imu: expected imu=ImuMeasurements, got {type(imu).__name__}")
        self.config = config or FusionConfig()
        self.imu = imu
        self.params = preintegration_params(imu)
        self.covariances = covariances
        self._pose0 = as_pose("initial_pose", initial_pose)
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self._times: list[float] = []
        self._bridged = [False]
        self._guess = gtsam.Pose3(self._pose0)

    def add(self, step: RadarStep) -> PoseEstimate:
        """Append the IMU factor of the interval and, for a valid step, the radar factors.

        Parameters
        ----------
        step : RadarStep
            The next interval (body twist [m/s, rad/s] and covariance); the first step also
            sets the priors on ``X_0``, ``V_0`` and ``B_0``.

        Raises
        ------
        DataFormatError
            If the IMU samples do not cover the interval.
        """
        k = len(self._times) - 1 if self._times else 0
        if not self._times:
            self._times.append(step.t_start_s)
            nz = self.imu.noise
            self.graph.add(pose_prior(X(0), self._pose0, self.config))
            r0 = self._pose0[:3, :3]
            v0 = r0 @ step.twist[:3]
            cov_v0 = r0 @ step.covariance[:3, :3] @ r0.T + _VELOCITY_PRIOR_STD_MPS**2 * np.eye(3)
            self.graph.add(gtsam.PriorFactorVector(V(0), v0, gtsam.noiseModel.Gaussian.Covariance(cov_v0)))
            bias_sigmas = np.array([nz.accel_bias_prior_std] * 3 + [nz.gyro_bias_prior_std] * 3)
            self.graph.add(
                gtsam.PriorFactorConstantBias(Bk(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas))
            )
            self.initial.insert(X(0), gtsam.Pose3(self._pose0))
            self.initial.insert(V(0), v0)
            self.initial.insert(Bk(0), gtsam.imuBias.ConstantBias())
        pim = preintegrate(self.imu, step.t_start_s, step.t_end_s, self.params)
        self.graph.add(gtsam.CombinedImuFactor(X(k), V(k), X(k + 1), V(k + 1), Bk(k), Bk(k + 1), pim))
        if step.measured:
            # The interval's constant twist holds at both of its ends; each end gets half the weight.
            self.graph.add(radar_between_factor(X(k), X(k + 1), step, self.config))
            for j in (k, k + 1):
                self.graph.add(
                    body_velocity_factor(
                        X(j), V(j), step.twist[:3], 2 * _DOUBLE_USE_INFLATION * step.covariance[:3, :3], self.config
                    )
                )
        self._guess = self._guess.compose(gtsam.Pose3.Expmap(to_gtsam_twist(step.twist) * step.dt_s))
        self.initial.insert(X(k + 1), self._guess)
        self.initial.insert(V(k + 1), self._guess.rotation().matrix() @ step.twist[:3])
        self.initial.insert(Bk(k + 1), gtsam.imuBias.ConstantBias())
        self._times.append(step.t_end_s)
        self._bridged.append(not step.measured)
        return PoseEstimate(step.t_end_s, self._guess.matrix(), None, not step.measured)

    def optimize(self) -> gtsam.Values:
        """Levenberg-Marquardt solution from the radar dead-reckoning guess.

        Returns
        -------
        gtsam.Values
            Poses ``X(k)``, world velocities ``V(k)`` [m/s] and biases ``Bk(k)``.
        """
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(100)
        params.setRelativeErrorTol(1e-12)
        params.setAbsoluteErrorTol(0.0)
        params.setLinearSolverType("MULTIFRONTAL_QR")  # Cholesky fails on weak-rotation graphs
        return optimize_or_raise(self.graph, self.initial, params, self.name)

    def trajectory(self) -> Trajectory:
        """The smoothed body trajectory (and marginal pose covariances when asked).

        Returns
        -------
        Trajectory
            ``n_steps + 1`` poses; (6, 6) covariances in (v, omega) order, or None when not
            asked or when GTSAM cannot compute the marginals.
        """
        result = self.optimize()
        n = len(self._times)
        poses = np.array([result.atPose3(X(k)).matrix() for k in range(n)])
        covs = None
        if self.covariances:
            try:
                marginals = gtsam.Marginals(self.graph, result)
                covs = np.array([to_gtsam_covariance(marginals.marginalCovariance(X(k))) for k in range(n)])
            except RuntimeError:  # GTSAM finds the joint system too ill-conditioned: no covariances
                covs = None
        self.result = result
        return Trajectory(np.array(self._times), poses, covs, self.name, np.array(self._bridged))

    def biases(self) -> NDArray[np.float64]:
        """(N, 6) estimated (accelerometer, gyroscope) biases of the last :meth:`trajectory` call.

        Returns
        -------
        (N, 6) array
            Accelerometer [m/s^2] then gyroscope [rad/s] bias at each boundary.
        """
        return np.array([self.result.atConstantBias(Bk(k)).vector() for k in range(len(self._times))])

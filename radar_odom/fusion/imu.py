"""Simulated IMU (with the calibration errors of a real one) and radar-inertial odometry with
GTSAM's combined IMU preintegration.

The IMU sits in the vehicle body frame. Its sample ``i`` holds over ``[t_i, t_{i+1})``:
gyroscope ``omega_i`` and accelerometer specific force ``f_i = R_i^T (a_i - g)`` with
``g = (0, 0, -g0)`` in the world frame, distorted by the sensor's errors (:class:`ImuErrors`:
initial biases, scale factors, axis misalignment, a time offset to the radar's clock) and
corrupted by bias random walk and white noise (:class:`ImuNoise`).

Graph (``gtsam-imu``)
---------------------
Per boundary ``k``: pose ``X_k``, world velocity ``V_k``, bias ``B_k``.

* Priors on ``X_0`` (the initial pose), ``V_0`` (wide: the radar's first estimate is counted
  by its own factor, not here) and ``B_0`` (zero mean, the stated bias prior).
* A ``CombinedImuFactor`` per interval from the preintegrated samples (the bias random walk
  inside it).
* ONE radar factor per measured step on ``(X_k, V_k, X_{k+1}, V_{k+1})``
  (:func:`error_radar_twist`): it predicts the radar-frame twist from the states,
  ``v_r = R_br^T (v_b + w_b x p_br)``, ``w_r = R_br^T w_b``, with ``v_b`` the mean of the body
  velocities ``R_k^T V_k`` and ``R_{k+1}^T V_{k+1}`` and ``w_b = Log(R_k^T R_{k+1}) / dt`` the
  states' rotation rate (tied to the gyro by the IMU factor, so the lever arm comes from the
  IMU, not from the radar's own rotation), against ``step.radar_twist`` with
  ``step.radar_covariance``; the components an estimator does not observe (variance
  >= 1e4) are marginalised out (dropped).
* With ``FusionConfig.vehicle`` a vehicle factor per boundary (:func:`error_vehicle_velocity`):
  the body's lateral velocity as the rear tyres' side slip gives it (``vy + D0 vx^2 wz``, wz
  from the gyroscope over the step, the statement loosened with the lateral acceleration)
  and its vertical velocity zero, within the model's standard deviations. It is counted here
  once; ``step.twist`` (which has it fused in already) is not used.

A bridged interval is carried by the IMU factor (and the vehicle factor) alone.

Calibration errors that the factor graph does not estimate are stated, not ignored: scale
factors and misalignment are folded into the noise model (:meth:`ImuNoise.covering` widens
the bias prior and the bias random walk by what those errors do to the measurements on a
platform with the stated :class:`~radar_odom.fusion.base.VehicleDynamics`, see its Notes);
a clock offset between the IMU and the radar widens each radar factor along the direction
the motion changes in (:func:`time_offset_covariance`).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields, replace
from functools import partial
from typing import Any, ClassVar

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.fusion.base import (
    FusionConfig,
    PoseEstimate,
    RadarStep,
    VehicleDynamics,
    as_pose,
    register_backend,
)
from radar_odom.fusion.graph import X, _noise, optimize_or_raise, pose_prior, to_gtsam_covariance
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.motion import PiecewiseTwistTrajectory, hat, so3_log

__all__ = [
    "ImuNoise",
    "ImuErrors",
    "SimulatedImuErrors",
    "ImuMeasurements",
    "simulate_imu",
    "preintegration_params",
    "preintegrate",
    "error_radar_twist",
    "radar_twist_factor",
    "time_offset_covariance",
    "error_vehicle_velocity",
    "vehicle_velocity_factor",
    "GraphImu",
]

STANDARD_GRAVITY_MPS2 = 9.81
"""Magnitude of gravity [m/s^2]; the world z axis points up."""
UNOBSERVED_VARIANCE = 1e4
"""A radar twist component with at least this variance [SI^2] is not observed (Doppler-only
estimators report 1e6 on the rotation) and is left out of the radar factor."""
_INTEGRATION_VARIANCE = 1e-10
"""Integration uncertainty of the preintegration [m^2]."""
_VELOCITY_PRIOR_STD_MPS = 30.0
"""Standard deviation of the prior on the first world velocity [m/s]: wide (any road speed),
so that the first radar estimate is counted by its own factor only."""
_RADAR_VARIANCE_FLOOR = 1e-12
"""Variance added to every observed radar twist component [SI^2] (noiseless inputs stay invertible)."""
_ISAM2_RELINEARIZE_THRESHOLD = 0.0
"""iSAM2 relinearises a variable whose update exceeds this (any component, SI units): 0, every
variable at every update, i.e. one Gauss-Newton step on the whole graph per radar step.
With a threshold, which variables get relinearised flips with the last digits of the inputs
and the online poses with it: a relative 1e-7 change of the estimates moved the online ATE
by 12 % at 1e-3 and 2.4 % at 1e-5 on the stored runs, 0.03 % at 0; and 0.1 (once enough on
the smooth seeded drive) left a recorded drive at 20 m/s linearised at headings corrected
by milliradians since (online ATE 1.75 times dead reckoning's on sequence_105 with yuan's
estimates; 0.25 at 0). The time per step on these 300-400-step drives was the same as at
1e-5."""
_RATE_WINDOW_S = 0.1
"""Half of the span over which :func:`time_offset_covariance` differences the gyro [s]."""
_ISAM2_RELINEARIZE_SKIP = 1
"""iSAM2 checks for relinearisation every this many updates."""
_LM_MAX_ITERATIONS = 100
_LM_RELATIVE_TOL = 1e-12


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


def _require_non_negative(owner: str, name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{owner}.{name}: expected a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class ImuNoise:
    """IMU noise model (continuous time, as in Kalibr / GTSAM) and the calibration errors stated for it.

    The first six fields are the stochastic model of the preintegration; the last three are
    the datasheet's calibration uncertainties that the graph does not estimate (0: a perfectly
    calibrated sensor). :meth:`covering` folds scale and misalignment into the stochastic
    model; the back ends add the clock offset to each radar measurement
    (:func:`time_offset_covariance`).

    Raises
    ------
    ConfigError
        If one of the first six fields is not a finite positive number or one of the last
        three is negative or not finite.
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
    """Standard deviation of the initial accelerometer bias [m/s^2] (about 5 mg)."""
    gyro_bias_prior_std: float = 1e-3
    """Standard deviation of the initial gyroscope bias [rad/s] (about 0.06 deg/s)."""
    scale_factor_std: float = 0.0
    """Standard deviation of each axis's scale-factor error [-] (both sensors; 1e-3 = 0.1 %)."""
    misalignment_std_rad: float = 0.0
    """Standard deviation of each axis's misalignment towards each other axis [rad] (both sensors)."""
    time_offset_std_s: float = 0.0
    """Standard deviation (or bound) of the IMU's time offset to the radar's clock [s]."""

    def __post_init__(self) -> None:
        names = [f.name for f in fields(self)]
        for name in names[:6]:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise ConfigError(f"ImuNoise.{name}: expected a finite positive number, got {value!r}")
        for name in names[6:]:
            _require_non_negative("ImuNoise", name, getattr(self, name))

    @property
    def bias_prior_std(self) -> NDArray[np.float64]:
        """(6,) standard deviations of the initial (accelerometer [m/s^2], gyroscope [rad/s]) bias."""
        return np.array([self.accel_bias_prior_std] * 3 + [self.gyro_bias_prior_std] * 3)

    def covering(self, dynamics: VehicleDynamics, gravity_mps2: float = STANDARD_GRAVITY_MPS2) -> "ImuNoise":
        """A model without scale and misalignment errors whose bias prior and random walk cover them.

        Parameters
        ----------
        dynamics : VehicleDynamics
            What the platform does (linear and angular acceleration stds, correlation time).
        gravity_mps2 : float
            Magnitude of gravity [m/s^2] (the accelerometer's scale and misalignment act on it).

        Returns
        -------
        ImuNoise
            ``self`` when no scale or misalignment error is stated; otherwise a model with
            those two fields zero and the widened bias prior and random walk below.

        Notes
        -----
        A sensor with scale factors ``s`` and misalignment ``A`` (off-diagonal) measures
        ``(I + diag(s)) (I + A) x ~ x + (diag(s) + A) x``; per axis the error has the variance
        ``c^2 |x|^2 / 3`` of ``c^2 = s^2 + 2 m^2`` (one scale and two misalignment terms per
        axis). The graph sees it as part of the bias:

        * its constant part (gravity on the accelerometer) widens the bias prior by ``c g``
          (the gyroscope's constant part, ``c`` times the Earth rate, is ignored);
        * its varying part changes as the platform's motion does. The dynamics model the
          twist as a random walk of density ``q = 2 sigma^2 tau`` (:attr:`VehicleDynamics.twist_psd`),
          so ``c x`` is one of density ``c^2 q``, added to the bias random walk.

        A time offset ``delta`` is not folded in here: it adds ``delta x'``, zero mean and
        bounded (its integral over any interval is ``delta`` times the change of ``x``), which
        is no bias. The back ends add it to each radar measurement instead, along the
        direction the motion changes in (:func:`time_offset_covariance`); ``time_offset_std_s``
        is kept. (Widening the gyroscope's bias prior by ``delta`` times the stated angular
        acceleration, as this did before, let the heading drift five times faster than the
        sensor's own bias allows.)
        """
        c2 = self.scale_factor_std**2 + 2 * self.misalignment_std_rad**2
        if c2 == 0:
            return self
        q_lin, q_ang = dynamics.twist_psd[0], dynamics.twist_psd[3]
        return replace(
            self,
            accel_bias_random_walk=math.sqrt(self.accel_bias_random_walk**2 + c2 * q_lin),
            gyro_bias_random_walk=math.sqrt(self.gyro_bias_random_walk**2 + c2 * q_ang),
            accel_bias_prior_std=math.sqrt(self.accel_bias_prior_std**2 + c2 * gravity_mps2**2),
            scale_factor_std=0.0,
            misalignment_std_rad=0.0,
        )


@dataclass(frozen=True)
class ImuErrors:
    """Calibration errors of a simulated IMU, drawn from the seeded generator of :func:`simulate_imu`.

    Defaults are those of an automotive MEMS IMU after factory calibration; set a field to
    0 (or ``initial_bias`` to False) to switch that error off. Every random draw is made
    whether or not its error is on, so switching one off leaves the others' realisations
    (and the white noise) unchanged.

    Raises
    ------
    ConfigError
        If a standard deviation is negative or not finite, or ``time_offset_s`` is not finite.
    """

    initial_bias: bool = True
    """Draw the initial accelerometer and gyroscope biases from the noise model's bias prior
    (``ImuNoise.accel_bias_prior_std``, ``gyro_bias_prior_std``: 0.05 m/s^2 and 1e-3 rad/s
    by default), so that the zero-mean prior of the back end is honest."""
    scale_factor_std: float = 1e-3
    """Standard deviation of each axis's scale-factor error of both sensors [-] (0.1 %)."""
    misalignment_std_rad: float = 1e-3
    """Standard deviation of each axis's tilt towards each of the two others [rad] (both
    sensors; non-orthogonal axes, 0.06 deg)."""
    time_offset_s: float = 5e-3
    """The IMU's time stamps are late by this much against the radar's clock [s]: the sample
    stamped ``t`` measures the motion at ``t - time_offset_s`` (a fixed, unestimated offset
    of a few milliseconds between two sensors' clocks)."""

    def __post_init__(self) -> None:
        if not isinstance(self.initial_bias, bool):
            raise ConfigError(f"ImuErrors.initial_bias: expected a bool, got {self.initial_bias!r}")
        _require_non_negative("ImuErrors", "scale_factor_std", self.scale_factor_std)
        _require_non_negative("ImuErrors", "misalignment_std_rad", self.misalignment_std_rad)
        if isinstance(self.time_offset_s, bool) or not isinstance(self.time_offset_s, (int, float)) or not math.isfinite(self.time_offset_s):
            raise ConfigError(f"ImuErrors.time_offset_s: expected a finite number [s], got {self.time_offset_s!r}")

    @classmethod
    def none(cls) -> "ImuErrors":
        """No calibration error (biases still start at zero)."""
        return cls(False, 0.0, 0.0, 0.0)

    def stated(self, noise: ImuNoise) -> ImuNoise:
        """``noise`` with these errors' magnitudes as its stated calibration uncertainties.

        Parameters
        ----------
        noise : ImuNoise
            The sensor's stochastic model.

        Returns
        -------
        ImuNoise
            With ``scale_factor_std``, ``misalignment_std_rad`` and ``time_offset_std_s`` at
            least as large as those of this error model.
        """
        return replace(
            noise,
            scale_factor_std=max(noise.scale_factor_std, self.scale_factor_std),
            misalignment_std_rad=max(noise.misalignment_std_rad, self.misalignment_std_rad),
            time_offset_std_s=max(noise.time_offset_std_s, abs(self.time_offset_s)),
        )


@dataclass(frozen=True, eq=False)
class SimulatedImuErrors:
    """The calibration errors one :func:`simulate_imu` call realised (the truth a pipeline states).

    The arrays are stored read-only.
    """

    model: ImuErrors
    """The error model they were drawn from."""
    initial_bias: NDArray[np.float64]
    """(6,) accelerometer [m/s^2] then gyroscope [rad/s] bias at the first sample."""
    accel_scale: NDArray[np.float64]
    """(3,) accelerometer scale-factor errors [-] (the axis reads ``1 + s`` times the truth)."""
    gyro_scale: NDArray[np.float64]
    """(3,) gyroscope scale-factor errors [-]."""
    accel_misalignment: NDArray[np.float64]
    """(3, 3) accelerometer misalignment ``I + A`` (``A`` off-diagonal, [rad])."""
    gyro_misalignment: NDArray[np.float64]
    """(3, 3) gyroscope misalignment ``I + A``."""
    time_offset_s: float
    """The sample stamped ``t`` measures the motion at ``t - time_offset_s`` [s]."""

    def __post_init__(self) -> None:
        for name in ("initial_bias", "accel_scale", "gyro_scale", "accel_misalignment", "gyro_misalignment"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def accel_matrix(self) -> NDArray[np.float64]:
        """(3, 3) ``(I + diag(s)) (I + A)``: measured = this @ true specific force (+ bias, noise)."""
        return np.diag(1.0 + self.accel_scale) @ self.accel_misalignment

    @property
    def gyro_matrix(self) -> NDArray[np.float64]:
        """(3, 3) ``(I + diag(s)) (I + A)`` of the gyroscope."""
        return np.diag(1.0 + self.gyro_scale) @ self.gyro_misalignment

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record: the model's settings and the realised values (SI units).

        Returns
        -------
        dict
            ``model`` (the :class:`ImuErrors` fields), ``initial_bias`` (6 floats),
            ``accel_scale``, ``gyro_scale`` (3 each), ``accel_misalignment``,
            ``gyro_misalignment`` (3 x 3 nested lists) and ``time_offset_s``.
        """
        return {
            "model": asdict(self.model),
            "initial_bias": self.initial_bias.tolist(),
            "accel_scale": self.accel_scale.tolist(),
            "gyro_scale": self.gyro_scale.tolist(),
            "accel_misalignment": self.accel_misalignment.tolist(),
            "gyro_misalignment": self.gyro_misalignment.tolist(),
            "time_offset_s": float(self.time_offset_s),
        }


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
    """Noise model of the sensor (with the calibration uncertainties it states)."""
    gravity_mps2: float = STANDARD_GRAVITY_MPS2
    """Magnitude of gravity, along world -z [m/s^2]."""
    true_bias: NDArray[np.float64] | None = None
    """(M, 6) simulated biases (accelerometer, gyroscope), for diagnostics; None for real data."""
    simulated: SimulatedImuErrors | None = None
    """The calibration errors a simulation realised; None for real data (or no simulated errors)."""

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
            if bias.shape != (t.size, 6):
                raise DataFormatError(f"ImuMeasurements.true_bias: expected shape ({t.size}, 6), got {bias.shape}")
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

    def mean(self, t0_s: float, t1_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Time-weighted mean (specific force [m/s^2], rate [rad/s]) over ``[t0_s, t1_s]``.

        Each sample holds until the next one (the last one indefinitely); an empty interval
        gives the sample in force at ``t0_s``.

        Raises
        ------
        ConfigError
            If ``t1_s < t0_s``.

        Returns
        -------
        ((3,) array, (3,) array)
        """
        if not t1_s >= t0_s:
            raise ConfigError(f"ImuMeasurements.mean: expected t1_s >= t0_s, got [{t0_s}, {t1_s}]")
        t = self.times_s
        lo = max(int(np.searchsorted(t, t0_s, side="right")) - 1, 0)
        hi = max(int(np.searchsorted(t, t1_s, side="left")), lo + 1)
        weights = np.diff(np.clip(np.append(t[lo:hi], np.inf), t0_s, t1_s))
        total = weights.sum()
        if total <= 0:
            return self.accel_mps2[lo].copy(), self.gyro_radps[lo].copy()
        return weights @ self.accel_mps2[lo:hi] / total, weights @ self.gyro_radps[lo:hi] / total

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable description for a pipeline's settings: rate, noise model and,
        for a simulation, the realised calibration errors.

        Returns
        -------
        dict
            ``n_samples``, ``rate_hz``, ``t_start_s``, ``t_end_s``, ``gravity_mps2``, ``noise``
            (the :class:`ImuNoise` fields) and ``simulated``
            (:meth:`SimulatedImuErrors.to_dict`, or None).
        """
        return {
            "n_samples": int(self.times_s.size),
            "rate_hz": 1.0 / self.period_s,
            "t_start_s": float(self.times_s[0]),
            "t_end_s": float(self.times_s[-1]),
            "gravity_mps2": float(self.gravity_mps2),
            "noise": asdict(self.noise),
            "simulated": None if self.simulated is None else self.simulated.to_dict(),
        }


def _misalignment(offdiag: NDArray[np.float64]) -> NDArray[np.float64]:
    """``I + A`` with the six off-diagonal entries of ``A`` from ``offdiag`` (row-major)."""
    out = np.eye(3)
    out[~np.eye(3, dtype=bool)] = offdiag
    return out


def simulate_imu(
    truth: PiecewiseTwistTrajectory,
    rate_hz: float,
    t_start_s: float,
    t_end_s: float,
    rng: np.random.Generator,
    noise: ImuNoise | None = None,
    initial_bias: ArrayLike | None = None,
    gravity_mps2: float = STANDARD_GRAVITY_MPS2,
    errors: ImuErrors | None = None,
) -> ImuMeasurements:
    """Simulate a body-frame IMU along a ground-truth body trajectory.

    Parameters
    ----------
    truth : PiecewiseTwistTrajectory
        Body trajectory (poses and piecewise-constant body twists).
    rate_hz : float
        Sample rate, 100-400 Hz typically [Hz].
    t_start_s, t_end_s : float
        Time span to cover [s].
    rng : numpy.random.Generator
        Seeded generator; every random quantity (errors, bias walk, white noise) comes from it.
    noise : ImuNoise, optional
        Sensor noise model; defaults when None.
    initial_bias : (6,) array, optional
        Accelerometer then gyroscope bias at ``t_start_s`` [m/s^2, rad/s]. When None: drawn
        from the noise model's bias prior if ``errors.initial_bias``, else zero.
    gravity_mps2 : float
        Magnitude of gravity along world -z [m/s^2].
    errors : ImuErrors, optional
        Calibration errors to simulate; None: none (an ideal sensor with white noise and bias
        random walk only; the random stream is then that of earlier versions).

    Returns
    -------
    ImuMeasurements
        Samples at ``t_start_s + i / rate_hz`` covering ``[t_start_s, t_end_s]``, with the
        simulated biases in ``true_bias``. With ``errors``: the realised errors in
        ``simulated`` and their magnitudes stated in ``noise`` (:meth:`ImuErrors.stated`),
        so that a back end that reads the noise model accounts for them.

    Raises
    ------
    ConfigError
        If ``rate_hz`` is not positive, ``t_end_s <= t_start_s``, ``initial_bias`` is not
        (6,) or ``errors`` is not an :class:`ImuErrors`.

    Notes
    -----
    For sample ``i`` over ``[t_i, t_{i+1}]`` (``dt = 1 / rate``) at the true times
    ``s_i = t_i - delta`` (``delta`` the time offset):
    ``omega_i = Log(R(s_i)^T R(s_{i+1})) / dt`` and ``a_i = (v_w(s_{i+1}) - v_w(s_i)) / dt``
    with ``v_w = R v_body``, ``f_i = R(s_i)^T (a_i - g)``; so that noiseless samples
    integrated the way GTSAM does reproduce the rotation and velocity at the sample times.
    Measurements are ``K_a f_i + b_a + n_a`` and ``K_g omega_i + b_g + n_g`` with
    ``K = (I + diag(s)) (I + A)`` (scale factors ``s``, misalignment ``A``), ``n ~ N(0,
    density^2 / dt)`` and the biases performing a random walk of variance ``rw^2 dt`` per
    sample. The error draws (when ``errors`` is given) come first: 6 bias, 3 + 3 scale,
    6 + 6 misalignment standard normals.
    """
    noise = noise or ImuNoise()
    if not (rate_hz > 0 and t_end_s > t_start_s):
        raise ConfigError(f"simulate_imu: expected rate_hz > 0 and t_end_s > t_start_s, got {rate_hz}, {t_start_s}, {t_end_s}")
    if errors is not None and not isinstance(errors, ImuErrors):
        raise ConfigError(f"simulate_imu: expected errors=ImuErrors or None, got {type(errors).__name__}")
    realised: SimulatedImuErrors | None = None
    if errors is not None:
        draws = rng.standard_normal(24)
        drawn_bias = draws[:6] * noise.bias_prior_std if errors.initial_bias else np.zeros(6)
        scale = draws[6:12] * errors.scale_factor_std
        mis = draws[12:24] * errors.misalignment_std_rad
        bias_start = drawn_bias if initial_bias is None else np.array(initial_bias, dtype=np.float64)
        if bias_start.shape != (6,):
            raise ConfigError(f"simulate_imu: initial_bias must have shape (6,), got {bias_start.shape}")
        realised = SimulatedImuErrors(
            errors, bias_start, scale[:3], scale[3:], _misalignment(mis[:6]), _misalignment(mis[6:]),
            float(errors.time_offset_s),
        )
    dt = 1.0 / rate_hz
    n = int(np.ceil((t_end_s - t_start_s) / dt - 1e-9))
    t = t_start_s + np.arange(n + 1) * dt
    s = t - (realised.time_offset_s if realised is not None else 0.0)
    poses = truth.poses(s)
    v_world = np.einsum("nij,nj->ni", poses[:, :3, :3], truth.twist_at(s)[:, :3])
    g = np.array([0.0, 0.0, -gravity_mps2])
    rot = poses[:, :3, :3]
    gyro = np.array([so3_log(rot[i].T @ rot[i + 1]) / dt for i in range(n)])
    accel_world = np.diff(v_world, axis=0) / dt
    accel = np.einsum("nji,nj->ni", rot[:-1], accel_world - g)
    if realised is not None:
        accel = accel @ realised.accel_matrix.T
        gyro = gyro @ realised.gyro_matrix.T
        bias0 = realised.initial_bias
    else:
        bias0 = np.zeros(6) if initial_bias is None else np.array(initial_bias, dtype=np.float64)
        if bias0.shape != (6,):
            raise ConfigError(f"simulate_imu: initial_bias must have shape (6,), got {bias0.shape}")
    rw = np.array([noise.accel_bias_random_walk] * 3 + [noise.gyro_bias_random_walk] * 3)
    steps = rng.standard_normal((n, 6)) * rw * np.sqrt(dt)
    bias = bias0 + np.vstack([np.zeros((1, 6)), np.cumsum(steps[:-1], axis=0)])
    white = rng.standard_normal((n, 6)) * np.array(
        [noise.accel_noise_density] * 3 + [noise.gyro_noise_density] * 3
    ) / np.sqrt(dt)
    stated = noise if errors is None else errors.stated(noise)
    return ImuMeasurements(
        t[:-1], accel + bias[:, :3] + white[:, :3], gyro + bias[:, 3:] + white[:, 3:], stated, gravity_mps2, bias,
        realised,
    )


def preintegration_params(imu: ImuMeasurements, dynamics: VehicleDynamics | None = None) -> gtsam.PreintegrationCombinedParams:
    """GTSAM combined preintegration parameters from the sensor's noise model (z up).

    Parameters
    ----------
    imu : ImuMeasurements
        Gives the gravity magnitude [m/s^2] and the noise densities and bias random walks.
    dynamics : VehicleDynamics, optional
        The platform's dynamics, with which stated calibration errors are folded into the
        bias random walk (:meth:`ImuNoise.covering`); car dynamics when None.

    Returns
    -------
    gtsam.PreintegrationCombinedParams
        Covariances are the densities squared (continuous time).
    """
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(imu.gravity_mps2)
    nz = imu.noise.covering(dynamics or VehicleDynamics.car(), imu.gravity_mps2)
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


@dataclass(frozen=True, eq=False)
class _RadarModel:
    """What the radar factor is bound to: measurement, mounting, interval, observed components."""

    measured: NDArray[np.float64]
    """(m,) the observed components of the radar twist (v [m/s], omega [rad/s])."""
    observed: NDArray[np.intp]
    """(m,) their indices in (vx, vy, vz, wx, wy, wz)."""
    rotation_br: NDArray[np.float64]
    """(3, 3) ``R_br``."""
    lever_arm_m: NDArray[np.float64]
    """(3,) ``p_br`` [m]."""
    dt_s: float
    """Interval length [s]."""


def error_radar_twist(
    model: _RadarModel, this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None
) -> NDArray[np.float64]:
    """Radar factor on ``(X_k, V_k, X_{k+1}, V_{k+1})``: predicted minus measured radar twist, observed components.

    Parameters
    ----------
    model : _RadarModel
        Measurement and mounting (bound with :func:`functools.partial`).
    this : gtsam.CustomFactor
        The factor being evaluated (gives its four keys).
    values : gtsam.Values
        Current estimates of the variables.
    jacobians : list or None
        Filled with one Jacobian per key when not None: (m, 6) for a pose (GTSAM right
        perturbation, (omega, p) order), (m, 3) for a world velocity.

    Returns
    -------
    (m,) array
        ``h(x)[observed] - measured`` [m/s, rad/s].

    Notes
    -----
    ``v_b = (R_k^T V_k + R_{k+1}^T V_{k+1}) / 2``, ``w_b = Log(R_k^T R_{k+1}) / dt``,
    ``h = (R_br^T (v_b - [p_br]_x w_b), R_br^T w_b)`` (the radar twist ``Ad(T_br^-1) xi_b``).
    Derivatives (right perturbations ``R Exp(theta)``): ``d(R^T V)/dtheta = [R^T V]_x``,
    ``d(R^T V)/dV = R^T``; with ``phi = Log(R_k^T R_{k+1})`` and ``J = J_r^-1(phi)``,
    ``dw_b/dtheta_k = -J R_rel^T / dt``, ``dw_b/dtheta_{k+1} = J / dt``.
    """
    k0, k1, k2, k3 = this.keys()
    x0, x1 = values.atPose3(k0), values.atPose3(k2)
    r0, r1 = x0.rotation().matrix(), x1.rotation().matrix()
    vel0, vel1 = values.atVector(k1), values.atVector(k3)
    vb0, vb1 = r0.T @ vel0, r1.T @ vel1
    r_rel = r0.T @ r1
    h_log = np.zeros((3, 3), order="F")
    phi = gtsam.Rot3.Logmap(gtsam.Rot3(r_rel), h_log)
    w_b = phi / model.dt_s
    rt_br = model.rotation_br.T
    lever = hat(model.lever_arm_m)
    pred = np.concatenate([rt_br @ ((vb0 + vb1) / 2 - lever @ w_b), rt_br @ w_b])
    if jacobians is not None:
        obs = model.observed
        dw0 = -h_log @ r_rel.T / model.dt_s
        dw1 = h_log / model.dt_s
        for key_index, (dv_dth, dw_dth) in ((0, (hat(vb0) / 2, dw0)), (2, (hat(vb1) / 2, dw1))):
            jac = np.zeros((6, 6))
            jac[:3, :3] = rt_br @ (dv_dth - lever @ dw_dth)
            jac[3:, :3] = rt_br @ dw_dth
            jacobians[key_index] = jac[obs]
        for key_index, r in ((1, r0), (3, r1)):
            jac = np.zeros((6, 3))
            jac[:3] = rt_br @ r.T / 2
            jacobians[key_index] = jac[obs]
    return pred[model.observed] - model.measured


def radar_twist_factor(keys: tuple[int, int, int, int], step: RadarStep, config: FusionConfig) -> gtsam.CustomFactor | None:
    """The radar factor of a measured step (see :func:`error_radar_twist`).

    Parameters
    ----------
    keys : (int, int, int, int)
        Keys of ``X_k``, ``V_k``, ``X_{k+1}``, ``V_{k+1}``.
    step : RadarStep
        A measured step: ``radar_twist`` [m/s, rad/s], ``radar_covariance`` and
        ``extrinsics`` ``T_br`` (identity when None), ``dt_s`` [s].
    config : FusionConfig
        Gives the robust loss.

    Returns
    -------
    gtsam.CustomFactor or None
        Over the observed components (variance below :data:`UNOBSERVED_VARIANCE`) with their
        marginal covariance; None when none is observed.

    Raises
    ------
    DataFormatError
        If the step has no radar twist or its covariance is not (6, 6).
    """
    if step.radar_twist is None or step.radar_covariance is None:
        raise DataFormatError("gtsam-imu: expected a measured step with radar_twist and radar_covariance, got None")
    twist = np.asarray(step.radar_twist, dtype=np.float64)
    cov = np.asarray(step.radar_covariance, dtype=np.float64)
    if twist.shape != (6,) or cov.shape != (6, 6):
        raise DataFormatError(f"gtsam-imu: expected radar twist (6,) and covariance (6, 6), got {twist.shape}, {cov.shape}")
    observed = np.flatnonzero(np.diag(cov) < UNOBSERVED_VARIANCE)
    if observed.size == 0:
        return None
    t_br = np.eye(4) if step.extrinsics is None else np.asarray(step.extrinsics, dtype=np.float64)
    marginal = cov[np.ix_(observed, observed)]
    marginal = (marginal + marginal.T) / 2 + _RADAR_VARIANCE_FLOOR * np.eye(observed.size)
    model = _RadarModel(twist[observed].copy(), observed, t_br[:3, :3].copy(), t_br[:3, 3].copy(), float(step.dt_s))
    return gtsam.CustomFactor(_noise(marginal, config, robust=True), list(keys), partial(error_radar_twist, model))


def _mean_yaw_rate(imu: ImuMeasurements, t0: float, t1: float) -> float:
    """Mean z gyroscope reading over ``[t0, t1]`` [rad/s] (samples hold until the next)."""
    return float(imu.mean(t0, t1)[1][2])


def time_offset_covariance(
    imu: ImuMeasurements,
    t0_s: float,
    t1_s: float,
    rotation: ArrayLike,
    body_velocity_mps: ArrayLike,
    extrinsics: ArrayLike | None,
    offset_std_s: float,
) -> NDArray[np.float64]:
    """Covariance (6, 6) of the radar twist's mismatch with the IMU's over a step when the
    IMU's clock is off the radar's by an unknown ``delta`` of standard deviation ``offset_std_s``.

    The IMU then describes the motion at ``t - delta``: its states differ from the radar's
    twist at ``t`` by ``delta`` times the twist's rate of change, a rank-one error along the
    direction the motion is changing in. It is bounded (no bias, no drift: its integral over
    any interval is ``delta`` times the change of the twist), so it belongs to the comparison
    of the two sensors, not to the IMU's bias. The rate of change comes from the IMU:
    ``d(v_b)/dt = f + R^T g - w x v_b`` over the step and ``dw/dt`` from the gyro's means over
    the two halves of the last ``2 max(T, 0.1 s)`` before the step's end, carried to the radar
    frame as ``v_r = R_br^T (v_b + w x p_br)``, ``w_r = R_br^T w``. Meant for offsets of a few
    milliseconds: a larger one also shifts the poses (``delta`` times the velocity and the
    yaw rate, for as long as a manoeuvre lasts), which no per-step term covers; calibrate it.

    Parameters
    ----------
    imu : ImuMeasurements
        Covering ``[t0_s, t1_s]``.
    t0_s, t1_s : float
        The step [s].
    rotation : (3, 3) array
        Body-to-world rotation during the step (for gravity in the body frame).
    body_velocity_mps : (3,) array
        Body-frame velocity [m/s].
    extrinsics : (4, 4) array or None
        Radar pose in the body frame ``T_br`` (identity when None).
    offset_std_s : float
        Standard deviation of the clock offset [s]; 0 gives zeros.

    Returns
    -------
    (6, 6) array
        In the radar twist's (v [m/s], w [rad/s]) order [SI^2].
    """
    if offset_std_s == 0 or t1_s <= t0_s:
        return np.zeros((6, 6))
    f, w = imu.mean(t0_s, t1_s)
    # dw/dt from the gyro's means over the two halves of the last 2 W before the step's end
    # (causal): with W = 0.1 s the white noise leaves ~0.01 rad/s^2 (2e-4 rad/s/sqrt(Hz)),
    # where the two halves of an 18.5 ms step left ~0.3, more than a car's angular acceleration.
    start = max(float(imu.times_s[0]), t1_s - 2 * max(t1_s - t0_s, _RATE_WINDOW_S))
    half = (t1_s - start) / 2
    w_dot = (imu.mean(start + half, t1_s)[1] - imu.mean(start, start + half)[1]) / half
    r = np.asarray(rotation, dtype=np.float64)
    v_b = np.asarray(body_velocity_mps, dtype=np.float64)
    v_dot = f + r.T @ np.array([0.0, 0.0, -imu.gravity_mps2]) - np.cross(w, v_b)
    t_br = np.eye(4) if extrinsics is None else np.asarray(extrinsics, dtype=np.float64)
    r_br, p_br = t_br[:3, :3], t_br[:3, 3]
    d = np.concatenate([r_br.T @ (v_dot + np.cross(w_dot, p_br)), r_br.T @ w_dot])
    return offset_std_s**2 * np.outer(d, d)


def error_vehicle_velocity(
    this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None, slip: tuple[float, float] = (0.0, 0.0)
) -> NDArray[np.float64]:
    """Vehicle factor on ``(X, V)``: ``((R^T V)_y + D0 vx |vx| wz, (R^T V)_z)`` (2,).

    Parameters
    ----------
    this : gtsam.CustomFactor
        The factor being evaluated (gives its keys).
    values : gtsam.Values
        Current estimates of the variables.
    jacobians : list or None
        Filled when not None: for the pose rows 1-2 of ``[[R^T V]_x, 0]`` (2, 6), for the
        velocity rows 1-2 of ``R^T`` (2, 3), the lateral row plus ``2 D0 |vx| wz`` times row 0.
    slip : (float, float)
        ``(D0, wz)``: the stated rear-axle compliance [rad per m/s^2] and the yaw rate the
        gyroscope gave over the step [rad/s] (:meth:`~radar_odom.fusion.base.VehicleModel.lateral`).

    Returns
    -------
    (2,) array
        Body lateral statement and vertical velocity [m/s]; the vehicle model says zero.
    """
    d0, wz = slip
    pose = values.atPose3(this.keys()[0])
    vel = values.atVector(this.keys()[1])
    rt = pose.rotation().matrix().T
    v_body = rt @ vel
    if jacobians is not None:
        h_pose = np.zeros((3, 6))
        h_pose[:, :3] = hat(v_body)
        h_vel = rt.copy()
        k = 2 * d0 * abs(v_body[0]) * wz
        h_pose[1] += k * h_pose[0]
        h_vel[1] += k * h_vel[0]
        jacobians[0] = h_pose[1:]
        jacobians[1] = h_vel[1:]
    return np.array([v_body[1] + d0 * v_body[0] * abs(v_body[0]) * wz, v_body[2]])


def vehicle_velocity_factor(
    pose_key: int, vel_key: int, config: FusionConfig, vx_mps: float = 0.0, yaw_rate_radps: float = 0.0
) -> gtsam.CustomFactor:
    """The vehicle model's lateral and vertical statements (see :func:`error_vehicle_velocity`).

    Parameters
    ----------
    pose_key, vel_key : int
        Keys of the pose and world velocity at one boundary.
    config : FusionConfig
        ``config.vehicle`` gives the lateral statement and ``vertical_std_mps`` [m/s].
    vx_mps, yaw_rate_radps : float
        Forward speed [m/s] and gyroscope yaw rate [rad/s] at which the lateral statement is
        taken (:meth:`~radar_odom.fusion.base.VehicleModel.lateral`); 0: a straight road.

    Returns
    -------
    gtsam.CustomFactor

    Raises
    ------
    ConfigError
        If ``config.vehicle`` is None.
    """
    if config.vehicle is None:
        raise ConfigError("gtsam-imu: expected FusionConfig.vehicle for a vehicle factor, got None")
    _, lateral_std = config.vehicle.lateral(vx_mps, yaw_rate_radps)
    sigmas = np.array([lateral_std, config.vehicle.vertical_std_mps])
    slip = (config.vehicle.slip_compliance_rad_per_mps2, float(yaw_rate_radps))
    return gtsam.CustomFactor(
        gtsam.noiseModel.Diagonal.Sigmas(sigmas), [pose_key, vel_key], partial(error_vehicle_velocity, slip=slip)
    )


@register_backend("gtsam-imu")
class GraphImu:
    """Radar-inertial odometry over poses, world velocities and IMU biases (see the module).

    Online: :meth:`add` inserts the step's factors into iSAM2 and returns the newest pose with
    its marginal covariance. Smoothed (``lag_s`` None): :meth:`trajectory` runs
    Levenberg-Marquardt over the whole graph from the iSAM2 estimate (to convergence) and
    returns every pose with its marginal covariance.

    With ``lag_s`` set the smoother keeps only the variables of the last ``lag_s`` seconds
    (GTSAM's ``IncrementalFixedLagSmoother``; older ones are marginalised into a prior on the
    window) and no copy of the graph, so the optimisation's memory and time per step stay
    bounded over any drive; what grows is the record of every pose and bias as last
    estimated (about 0.5 kB per step), which :meth:`trajectory` (the older poses as they left
    the window, without covariances) and :meth:`biases` return.

    Parameters
    ----------
    initial_pose : (4, 4) array, optional
        Body pose at the first boundary (its roll and pitch fix the direction of gravity);
        identity when None.
    config : FusionConfig, optional
        Initial-pose std, robust loss, vehicle model and dynamics (the latter widen the IMU
        noise model by its stated calibration errors, :meth:`ImuNoise.covering`).
    imu : ImuMeasurements
        Body-frame IMU samples covering all boundaries.
    covariances : bool
        Compute marginal pose covariances (online and smoothed).
    lag_s : float, optional
        Length of the fixed-lag window [s], at least one step; None keeps every variable
        (full iSAM2, and the whole graph for the smoothed solution).

    Raises
    ------
    ConfigError
        If ``imu`` is not :class:`ImuMeasurements`, ``initial_pose`` is not a rigid transform
        or ``lag_s`` is not a positive number (and, at :meth:`add`, shorter than the step).
    """

    name: ClassVar[str]
    """Registered name, ``"gtsam-imu"``."""
    modes: ClassVar[tuple[str, ...]] = ("online", "smoothed")
    needs_imu: ClassVar[bool] = True
    windowed: ClassVar[bool] = True

    def __init__(
        self,
        initial_pose: ArrayLike | None = None,
        config: FusionConfig | None = None,
        imu: ImuMeasurements | None = None,
        covariances: bool = True,
        lag_s: float | None = None,
    ) -> None:
        if not isinstance(imu, ImuMeasurements):
            raise ConfigError(f"gtsam-imu: expected imu=ImuMeasurements, got {type(imu).__name__}")
        if lag_s is not None and (
            isinstance(lag_s, bool) or not isinstance(lag_s, numbers.Real) or not (math.isfinite(lag_s) and lag_s > 0)
        ):
            raise ConfigError(f"gtsam-imu: expected lag_s None or > 0 [s], got {lag_s!r}")
        self.lag_s = None if lag_s is None else float(lag_s)
        self.config = config or FusionConfig()
        self.imu = imu
        self.noise = imu.noise.covering(self.config.dynamics, imu.gravity_mps2)
        """The noise model the graph uses (calibration errors folded in)."""
        self.rotation_rejected: list[int] = []
        """Steps (0-based) whose radar rotation the gyroscope contradicted (dropped, velocity kept)."""
        self.params = preintegration_params(imu, self.config.dynamics)
        self.covariances = covariances
        self._pose0 = as_pose("initial_pose", initial_pose)
        self.graph = gtsam.NonlinearFactorGraph()
        """Every factor so far (the smoother's graph); empty with ``lag_s``."""
        self.initial = gtsam.Values()
        """The initial guess of every variable (IMU predictions from the online estimate); empty with ``lag_s``."""
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(_ISAM2_RELINEARIZE_THRESHOLD)
        params.relinearizeSkip = _ISAM2_RELINEARIZE_SKIP
        # QR rather than Cholesky: the tight initial-pose prior next to weak velocity and bias
        # directions makes the incremental normal equations too ill-conditioned for Cholesky.
        params.setFactorization("QR")
        self.isam = gtsam.ISAM2(params) if self.lag_s is None else gtsam.IncrementalFixedLagSmoother(self.lag_s, params)
        self._times: list[float] = []
        self._bridged = [False]
        self.result: gtsam.Values | None = None
        self._final_poses: list[NDArray[np.float64]] = []
        """Windowed: each pose as last estimated (the older ones as they left the window)."""
        self._final_biases: list[NDArray[np.float64]] = []

    def _first_factors(self, step: RadarStep, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        self._times.append(step.t_start_s)
        graph.add(pose_prior(X(0), self._pose0, self.config))
        v0 = self._pose0[:3, :3] @ step.twist[:3]  # the mean is only a start: the prior is wide
        graph.add(gtsam.PriorFactorVector(V(0), v0, gtsam.noiseModel.Isotropic.Sigma(3, _VELOCITY_PRIOR_STD_MPS)))
        graph.add(
            gtsam.PriorFactorConstantBias(
                Bk(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(self.noise.bias_prior_std)
            )
        )
        if self.config.vehicle is not None:
            wz = _mean_yaw_rate(self.imu, step.t_start_s, step.t_end_s)
            graph.add(vehicle_velocity_factor(X(0), V(0), self.config, float(step.twist[0]), wz))
        values.insert(X(0), gtsam.Pose3(self._pose0))
        values.insert(V(0), v0)
        values.insert(Bk(0), gtsam.imuBias.ConstantBias())
        self._state = (gtsam.Pose3(self._pose0), np.asarray(v0, dtype=np.float64), gtsam.imuBias.ConstantBias())

    def add(self, step: RadarStep) -> PoseEstimate:
        """Insert the IMU factor of the interval, the radar factor of a measured step and the
        vehicle factor; update iSAM2 and return the newest pose.

        Parameters
        ----------
        step : RadarStep
            The next interval; a measured one brings ``radar_twist`` [m/s, rad/s],
            ``radar_covariance`` and ``extrinsics``. The first step also sets the priors.

        Returns
        -------
        PoseEstimate
            The online estimate of the pose at ``step.t_end_s`` (from this and earlier steps),
            with its marginal covariance ((v, omega) order) when ``covariances`` is set.

        Raises
        ------
        DataFormatError
            If the IMU samples do not cover the interval or a measured step lacks its radar twist.
        """
        if self.lag_s is not None and self.lag_s < step.dt_s:
            raise ConfigError(
                f"gtsam-imu: expected lag_s at least one step ({step.dt_s:.6g} s), got {self.lag_s:g} "
                "(the window would marginalise the pose it has just added)"
            )
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        k = len(self._times) - 1 if self._times else 0
        if not self._times:
            self._first_factors(step, graph, values)
        pose_k, vel_k, bias_k = self._state
        pim = preintegrate(self.imu, step.t_start_s, step.t_end_s, self.params, bias_k)
        graph.add(gtsam.CombinedImuFactor(X(k), V(k), X(k + 1), V(k + 1), Bk(k), Bk(k + 1), pim))
        predicted = pim.predict(gtsam.NavState(pose_k, vel_k), bias_k)
        if step.measured:
            step = self._with_time_offset(step, predicted)
            step = self._gate_rotation(step, pose_k, predicted.pose(), len(self._times) - 1)
            radar = radar_twist_factor((X(k), V(k), X(k + 1), V(k + 1)), step, self.config)
            if radar is not None:
                graph.add(radar)
        if self.config.vehicle is not None:
            v_body = predicted.pose().rotation().matrix().T @ np.asarray(predicted.velocity(), dtype=np.float64)
            wz = _mean_yaw_rate(self.imu, step.t_start_s, step.t_end_s) - float(bias_k.gyroscope()[2])
            graph.add(vehicle_velocity_factor(X(k + 1), V(k + 1), self.config, float(v_body[0]), wz))
        values.insert(X(k + 1), predicted.pose())
        values.insert(V(k + 1), predicted.velocity())
        values.insert(Bk(k + 1), bias_k)
        if self.lag_s is None:
            self.graph.push_back(graph)
            self.initial.insert(values)
            self.isam.update(graph, values)
        else:
            self._update_window(graph, values, k, step.t_end_s)
        pose = self.isam.calculateEstimatePose3(X(k + 1))
        self._state = (
            pose,
            np.asarray(self.isam.calculateEstimateVector(V(k + 1)), dtype=np.float64),
            self.isam.calculateEstimateConstantBias(Bk(k + 1)),
        )
        self._times.append(step.t_end_s)
        self._bridged.append(not step.measured)
        cov = to_gtsam_covariance(self.isam.marginalCovariance(X(k + 1))) if self.covariances else None
        return PoseEstimate(step.t_end_s, pose.matrix(), cov, not step.measured)

    def _update_window(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, k: int, t_end_s: float) -> None:
        """One fixed-lag update; record every estimate still in the window (the last one
        recorded for a variable is the one it left the window with)."""
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key in values.keys():
            stamps.insert((key, t_end_s if key in (X(k + 1), V(k + 1), Bk(k + 1)) else self._times[0]))
        self.isam.update(graph, values, stamps)
        estimate = self.isam.calculateEstimate()
        self._final_poses.append(np.zeros((4, 4)))
        self._final_biases.append(np.zeros(6))
        if k == 0:
            self._final_poses.append(np.zeros((4, 4)))
            self._final_biases.append(np.zeros(6))
        for j in range(k + 1, -1, -1):
            if not estimate.exists(X(j)):
                break
            self._final_poses[j] = estimate.atPose3(X(j)).matrix()
            self._final_biases[j] = estimate.atConstantBias(Bk(j)).vector()

    def _with_time_offset(self, step: RadarStep, predicted: gtsam.NavState) -> RadarStep:
        """The step with the stated IMU-radar clock offset's mismatch added to its radar
        covariance (:func:`time_offset_covariance`, at the IMU's prediction of the step's end)."""
        delta = self.imu.noise.time_offset_std_s
        if delta == 0 or step.radar_covariance is None:
            return step
        rot = predicted.pose().rotation().matrix()
        v_body = rot.T @ np.asarray(predicted.velocity(), dtype=np.float64)
        extra = time_offset_covariance(self.imu, step.t_start_s, step.t_end_s, rot, v_body, step.extrinsics, delta)
        return replace(step, radar_covariance=np.asarray(step.radar_covariance, dtype=np.float64) + extra)

    def _gate_rotation(self, step: RadarStep, pose_k: gtsam.Pose3, predicted: gtsam.Pose3, index: int) -> RadarStep:
        """The step with its radar rotation dropped when the gyroscope contradicts it.

        The rotation the radar claims is tested against the IMU's prediction over the step
        (``Log(R_k^T R_pred) / dt`` through the mounting), with the covariance of the claim
        plus the gyroscope's white noise over the step and its bias prior: past the
        chi-square gate of ``config.gate_probability`` the rotation block is marked
        unobserved (its velocity is kept) and the step index is listed in
        :attr:`rotation_rejected`. A raw-data estimator can claim rotation it cannot measure
        (cells holding several scatterers); the gyro measures it far better.
        """
        from scipy.stats import chi2

        cov = np.asarray(step.radar_covariance, dtype=np.float64)
        rot = [i for i in (3, 4, 5) if cov[i, i] < UNOBSERVED_VARIANCE]
        if not rot or step.radar_twist is None:
            return step
        t_br = np.eye(4) if step.extrinsics is None else np.asarray(step.extrinsics, dtype=np.float64)
        w_body = so3_log(pose_k.rotation().matrix().T @ predicted.rotation().matrix()) / step.dt_s
        w_radar = t_br[:3, :3].T @ w_body
        idx = np.array(rot)
        y = np.asarray(step.radar_twist, dtype=np.float64)[idx] - w_radar[idx - 3]
        gyro_var = self.noise.gyro_noise_density**2 / step.dt_s + self.noise.gyro_bias_prior_std**2
        s_cov = cov[np.ix_(idx, idx)] + gyro_var * np.eye(idx.size)
        nis = float(y @ np.linalg.solve(s_cov, y))
        if nis <= chi2.ppf(self.config.gate_probability, idx.size):
            return step
        self.rotation_rejected.append(index)
        dropped = cov.copy()
        dropped[3:, :] = 0.0
        dropped[:, 3:] = 0.0
        dropped[3:, 3:] = np.diag([max(cov[i, i], UNOBSERVED_VARIANCE * 100) for i in (3, 4, 5)])
        return replace(step, radar_covariance=dropped)

    def optimize(self) -> gtsam.Values:
        """Levenberg-Marquardt over the whole graph from the current iSAM2 estimate.

        Returns
        -------
        gtsam.Values
            Poses ``X(k)``, world velocities ``V(k)`` [m/s] and biases ``Bk(k)``.

        Raises
        ------
        EstimationError
            If no step has been added, or Levenberg-Marquardt makes no progress from a bad start.
        """
        if not self._times:
            raise EstimationError("gtsam-imu: expected at least one step before optimising, got none")
        if self.lag_s is not None:
            raise EstimationError(
                f"gtsam-imu: expected lag_s None to optimise the whole graph, got lag_s={self.lag_s} "
                "(the fixed-lag smoother keeps no copy of it)"
            )
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(_LM_MAX_ITERATIONS)
        params.setRelativeErrorTol(_LM_RELATIVE_TOL)
        params.setAbsoluteErrorTol(0.0)
        params.setLinearSolverType("MULTIFRONTAL_QR")  # Cholesky loses digits here: LM crawls
        return optimize_or_raise(self.graph, self.isam.calculateEstimate(), params, self.name)

    def _marginals(self, result: gtsam.Values) -> NDArray[np.float64] | None:
        """(n, 6, 6) marginal pose covariances ((v, omega) order) at ``result``, from one QR
        factorisation (iSAM2 with QR; GTSAM's ``Marginals`` uses Cholesky, which finds this
        system indeterminate); None when that fails."""
        params = gtsam.ISAM2Params()
        params.setFactorization("QR")
        try:
            solver = gtsam.ISAM2(params)
            solver.update(self.graph, result)
            return np.array([to_gtsam_covariance(solver.marginalCovariance(X(k))) for k in range(len(self._times))])
        except RuntimeError:  # GTSAM finds the joint system too ill-conditioned: no covariances
            return None

    def trajectory(self) -> Trajectory:
        """The smoothed body trajectory (and marginal pose covariances when asked).

        With ``lag_s``: every pose as last estimated (the older ones as they left the window),
        without covariances.

        Returns
        -------
        Trajectory
            ``n_steps + 1`` poses; (6, 6) covariances in (v, omega) order ([m^2, rad^2]), or
            None when not asked, when windowed or when GTSAM cannot compute the marginals.

        Raises
        ------
        EstimationError
            If no step has been added; without ``lag_s`` also as :meth:`optimize`.
        """
        n = len(self._times)
        if self.lag_s is not None:
            if not self._times:
                raise EstimationError("gtsam-imu: expected at least one step before the trajectory, got none")
            return Trajectory(np.array(self._times), np.array(self._final_poses), None, self.name, np.array(self._bridged))
        result = self.optimize()
        poses = np.array([result.atPose3(X(k)).matrix() for k in range(n)])
        covs = self._marginals(result) if self.covariances else None
        self.result = result
        return Trajectory(np.array(self._times), poses, covs, self.name, np.array(self._bridged))

    def biases(self) -> NDArray[np.float64]:
        """(N, 6) estimated (accelerometer, gyroscope) biases of the last :meth:`trajectory`
        call (with ``lag_s``: each as last estimated, no :meth:`trajectory` call needed).

        Returns
        -------
        (N, 6) array
            Accelerometer [m/s^2] then gyroscope [rad/s] bias at each boundary.

        Raises
        ------
        EstimationError
            If :meth:`trajectory` has not been called (windowed: if no step has been added).
        """
        if self.lag_s is not None:
            if not self._times:
                raise EstimationError("gtsam-imu: expected at least one step before biases(), got none")
            return np.array(self._final_biases)
        if self.result is None:
            raise EstimationError("gtsam-imu: expected trajectory() before biases(), got no smoothed solution")
        return np.array([self.result.atConstantBias(Bk(k)).vector() for k in range(len(self._times))])

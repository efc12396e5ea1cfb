"""Odometry from recorded radar detections: Doppler velocity per scan, registration, several radars, one twist filter.

The path by which a recording of detections (RadarScenes, and any loader of
:mod:`radar_odom.datasets`) becomes a trajectory; docs/real_recordings.md states the models.

1. :func:`~radar_odom.scan_velocity.scan_velocity`: each scan's sensor velocity from its
   Doppler profile (RANSAC), with its covariance.
2. :class:`~radar_odom.scan_registration.ScanRegistration`: each scan's static detections
   registered against its radar's previous scan, a yaw rate that no mounting error biases.
3. :class:`PlanarTwistFilter`: an extended Kalman filter (filterpy) on the vehicle's planar
   twist at its reference point and the cornering compliance, ``(v_x, v_y', omega, D)``, the
   radars' relative mounting yaws and, with registrations, the Doppler's slowly varying
   yaw-rate error ``b``. Stated dynamics: the forward speed is a random walk, the yaw rate the
   integral of an Ornstein-Uhlenbeck yaw acceleration (Singer's manoeuvre model); the lateral speed is the cornering slip ``-D v_x |v_x| omega`` plus a zero-mean
   Ornstein-Uhlenbeck process ``v_y'``; ``b`` an Ornstein-Uhlenbeck process. Each scan of
   radar i, mounted at ``(x_i, y_i)`` with yaw ``psi_i``, measures
   ``v_s = R(psi_i)^T (v_x - (omega + b) y_i, v_y + (omega + b) x_i)``, a registration measures
   ``omega``; a scan or registration whose innovation fails the chi-square gate is rejected (a
   scan dominated by moving targets, a failed RANSAC or ICP). Only the past enters: every
   output is the filter's state after that scan.
4. :func:`run_planar_odometry`: the twist, averaged over the two ends of each interval between
   scans, integrated as a constant-twist arc (SE(2)); the pose's covariance propagated to
   first order with the filter's short-term twist covariance and systematic speed and
   yaw-rate errors that persist over a stretch of road (:class:`FilterConfig`).

What the Doppler cannot see: a yaw error common to all radars' mountings rotates every sensor
velocity alike; with the lateral speed held near the slip model it becomes a yaw-rate bias
``delta v_x / x_i`` (about 0.005 rad/s per milliradian at 20 m/s with radars 3.7 m ahead of
the rear axle). Only radars at different ``x_i`` or an independent yaw rate separate it: the
registrations are that yaw rate, and ``b`` is where the bias goes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from radar_odom.datasets.base import Mounting, Scan
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.fusion.base import VehicleModel
from radar_odom.scan_registration import RegistrationConfig, ScanRegistration, YawRateMeasurement
from radar_odom.scan_velocity import ScanVelocity, ScanVelocityConfig, _positive, scan_velocity

__all__ = [
    "FilterConfig",
    "PlanarTwistFilter",
    "ScanVelocity",
    "ScanVelocityConfig",
    "TwistUpdate",
    "integrate_planar",
    "scan_velocity",
]


@dataclass(frozen=True)
class FilterConfig:
    """Stated vehicle dynamics and the gate of :class:`PlanarTwistFilter`.

    Raises
    ------
    ConfigError
        If a value is not positive (or negative, for the standard deviations that may be 0),
        or ``gate_probability`` is not in (0, 1).
    """

    speed_noise: float = 2.0
    """Forward-speed random walk [(m/s)^2 per s]: an acceleration that changes by about
    1.4 m/s^2 within a second."""
    yaw_rate_noise: float = 0.02
    """Yaw-rate random walk [(rad/s)^2 per s]: yaw accelerations of about 0.14 rad/s^2; used
    when ``yaw_acceleration_std_radps2`` is 0."""
    yaw_acceleration_std_radps2: float = 0.15
    """Above 0: the yaw acceleration is a state, an Ornstein-Uhlenbeck process of this
    stationary standard deviation and ``yaw_acceleration_correlation_s`` (Singer's manoeuvre
    model), and the yaw rate its integral, in place of the random walk. A car's yaw rate is
    smooth over a scan interval: at speed ``v`` its yaw acceleration is the lateral jerk over
    ``v``, and road driving keeps the lateral jerk below about 0.9 m/s^3 (the comfort limit
    road design uses for transition curves): 0.09 rad/s^2 at 10 m/s, 0.18 at 5 m/s. 0.15
    rad/s^2 over 1 s covers town and road speeds; the random walk's 0.02 (rad/s)^2 per s let
    the yaw rate move by 0.02 rad/s between two scans 19 ms apart. (The jerk over the current
    speed, 0.05 rad/s^2 at 18 m/s, made the yaw rate lag on the simulated drive of the tests:
    docs/real_recordings.md.)"""
    yaw_acceleration_correlation_s: float = 1.0
    """Correlation time of the yaw acceleration [s]: a transition curve's length in time."""
    vehicle: VehicleModel = field(default_factory=VehicleModel)
    """The vehicle's lateral statement, the fusion's (:meth:`~radar_odom.fusion.base.VehicleModel.lateral`):
    the reference point slips outwards in turns, ``v_y = -D0 v_x |v_x| omega`` (``D0`` the
    rear-axle cornering compliance, default 3 deg/g, the middle of passenger cars'
    1.5-4.5 deg/g, ``D``'s prior mean here), with a standard deviation that grows with the
    speed on a straight road (thrust angle, camber, crosswind) and with the compliance's
    uncertainty in turns (1.5 deg/g): the stationary spread of the lateral speed's
    deviation ``v_y'``. The pose's covariance carries the compliance's uncertainty as a
    systematic yaw-rate error ``sD v_x |v_x| omega / x_r`` (x_r the radars' mean distance
    ahead of the reference point)."""
    lateral_correlation_s: float = 0.5
    """Correlation time of the lateral speed's deviation ``v_y'`` [s]."""
    compliance_std_rad_per_mps2: float = 0.0
    """Prior standard deviation of ``D`` [rad per m/s^2]; above 0, ``D`` is a state of the
    filter, learned from the radars' agreement (the lateral speeds the radars see against the
    yaw rate from the left-right difference of their forward speeds). 0 (default): ``D`` held
    at its prior mean. On RadarScenes sequence 105 learning it (std 0.005, passenger cars being
    at 1-5 deg/g, 0.002-0.009) made the yaw rate worse (``evaluation/recording_odometry_variants.py``):
    the left-right difference is too weak a lever (1.4-1.75 m) to carry it."""
    mounting_yaw_std_rad: float = 0.002
    """Prior standard deviation of each radar's mounting-yaw error relative to the others' mean
    [rad]; above 0 these are states of the filter (constants), learned from the radars'
    agreement. Their mean is held at 0: it cannot be told from a lateral speed. 0: not estimated.
    On RadarScenes sequence 105 the estimates follow what the reference implies to within
    0.6 mrad; the drift is lower with them for the Doppler alone, and about the same with the
    registrations (docs/real_recordings.md)."""
    gate_probability: float = 0.999
    """A scan whose innovation's chi-square(2) exceeds this quantile is rejected, and so is a
    registration whose chi-square(1) does."""
    reset_after_s: float = 1.0
    """Without an accepted scan for this long the twist's covariance is reset to the initial
    one (the next scan re-initialises it) [s]."""
    initial_std: tuple[float, float, float] = (30.0, 1.0, 1.0)
    """Initial standard deviation of (v_x [m/s], v_y [m/s], omega [rad/s])."""
    systematic_speed_std_mps: float = 0.04
    """The pose's covariance carries errors of the twist that persist beyond one scan (the
    radars' azimuth errors over a stretch of road, an unmodelled slip): forward speed error,
    stationary standard deviation [m/s], an Ornstein-Uhlenbeck process."""
    systematic_yaw_rate_std_radps: float = 0.012
    """The Doppler's yaw-rate error that persists over a stretch of road [rad/s] (a yaw error
    common to the mountings, seen as a lateral speed; the radars' azimuth errors, seen in the
    left-right difference of forward speeds). A state of the filter, ``b``, an
    Ornstein-Uhlenbeck process: the radars' velocities are those of a vehicle turning at
    ``omega + b``, a registration (:mod:`radar_odom.scan_registration`) sees ``omega``. Without
    registrations ``b`` is not observable and stays at its prior, which the yaw rate's
    covariance then carries; the pose's covariance carries its current uncertainty as a
    systematic error."""
    systematic_correlation_s: float = 10.0
    """Correlation time of both [s]."""
    twist_error_correlation_s: float = 0.3
    """Correlation time of the filter's own twist error [s]: the pose integrates it as a
    process of this correlation, not as noise independent from scan to scan (which would make
    the pose more certain the more scans arrive, informative or not)."""

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, VehicleModel):
            raise ConfigError(f"FilterConfig.vehicle must be a VehicleModel, got {type(self.vehicle).__name__}")
        for name in ("speed_noise", "yaw_rate_noise", "yaw_acceleration_correlation_s", "lateral_correlation_s", "reset_after_s",
                     "systematic_correlation_s", "twist_error_correlation_s"):
            _positive("FilterConfig", name, getattr(self, name))
        for name in ("compliance_std_rad_per_mps2", "mounting_yaw_std_rad", "yaw_acceleration_std_radps2", "systematic_speed_std_mps",
                     "systematic_yaw_rate_std_radps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"FilterConfig.{name} must be a finite number >= 0, got {value!r}")
        if not (0 < self.gate_probability < 1):
            raise ConfigError(f"FilterConfig.gate_probability must be in (0, 1), got {self.gate_probability!r}")
        if len(self.initial_std) != 3:
            raise ConfigError(f"FilterConfig.initial_std: expected 3 values, got {self.initial_std!r}")
        for s in self.initial_std:
            _positive("FilterConfig", "initial_std", s)


@dataclass(frozen=True, eq=False)
class TwistUpdate:
    """The filter's state after one scan."""

    time_s: float
    twist: NDArray[np.float64]
    """(3,) (v_x [m/s], v_y [m/s], omega [rad/s]) of the vehicle's reference point."""
    covariance: NDArray[np.float64]
    """(3, 3) its covariance."""
    scan: ScanVelocity
    """The scan's own velocity fit."""
    accepted: bool
    """Whether the scan updated the twist (valid and within the gate)."""
    nis: float
    """Normalised innovation squared of the scan (NaN for an invalid scan)."""
    compliance: tuple[float, float] = (0.0, 0.0)
    """The cornering compliance ``D`` and its standard deviation [rad per m/s^2]."""
    short_term_covariance: NDArray[np.float64] | None = None
    """(3, 3) covariance of the twist's error that does not persist beyond a few scans: the
    yaw rate's without the part that follows the Doppler's slowly varying error ``b``
    (:attr:`persistent_yaw_rate_std`); None: :attr:`covariance`."""
    persistent_yaw_rate_std: float | None = None
    """Standard deviation of the yaw rate's error that persists over a stretch of road
    [rad/s]: with registrations, the part of it that follows the error of ``b``
    (``P_wb^2 / P_bb``: all of ``b``'s while the Doppler alone carries the yaw rate, little
    once registrations hold it); None: the stated
    :attr:`FilterConfig.systematic_yaw_rate_std_radps`."""
    registration: YawRateMeasurement | None = None
    """The yaw rate from registering the scan against its radar's previous one, if any."""
    registration_accepted: bool = False
    """Whether that registration updated the twist (within the gate)."""


def _rotation_t(yaw: float) -> NDArray[np.float64]:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s], [-s, c]])


def measurement_matrix(mounting: Mounting) -> NDArray[np.float64]:
    """(2, 3) map from the vehicle twist (v_x, v_y, omega) to the sensor's velocity in its frame."""
    lever = np.array([[1.0, 0.0, -mounting.y_m], [0.0, 1.0, mounting.x_m]])
    return _rotation_t(mounting.yaw_rad) @ lever


class PlanarTwistFilter:
    """Causal extended Kalman filter of the vehicle's planar twist from the scans of several radars.

    The state is ``(v_x, v_y', omega, D)``: ``v_y'`` the lateral speed's deviation from the
    cornering slip ``-D v_x |v_x| omega``, ``D`` the cornering compliance (a constant).

    Parameters
    ----------
    mountings : mapping
        Sensor id to :class:`~radar_odom.datasets.base.Mounting`.
    config : FilterConfig, optional
    registrations : bool
        Whether yaw rates from registration will come (:meth:`update_yaw_rate`); they add the
        Doppler's slowly varying yaw-rate error ``b`` to the state.
    """

    def __init__(
        self, mountings: Mapping[int, Mounting], config: FilterConfig | None = None, registrations: bool = False
    ) -> None:
        from filterpy.kalman import ExtendedKalmanFilter
        from scipy.stats import chi2

        if not mountings:
            raise ConfigError("PlanarTwistFilter: expected at least one mounting, got none")
        self.config = config or FilterConfig()
        self.mountings = dict(mountings)
        self._slot = {sid: 4 + j for j, sid in enumerate(sorted(self.mountings))}  # mounting-yaw states
        self._gate = float(chi2.ppf(self.config.gate_probability, 2))
        self._gate_1 = float(chi2.ppf(self.config.gate_probability, 1))
        # The Doppler's slowly varying yaw-rate error b (systematic_yaw_rate_std_radps): a state
        # only when registrations measure the yaw rate apart from it.
        self.registrations = bool(registrations)
        self._bias: int | None = 4 + len(self._slot) if self.registrations else None
        n = 4 + len(self._slot) + self.registrations
        self._yaw_acc: int | None = None
        if self.config.yaw_acceleration_std_radps2 > 0:
            self._yaw_acc = n
            n += 1
        self._ekf = ExtendedKalmanFilter(dim_x=n, dim_z=2)
        self._ekf.x = np.zeros((n, 1))
        self._ekf.x[3, 0] = self.config.vehicle.slip_compliance_rad_per_mps2
        self._ekf.P = np.zeros((n, n))
        self._ekf.P[:4, :4] = np.diag([*np.square(self.config.initial_std), self.config.compliance_std_rad_per_mps2**2])
        m = len(self._slot)
        # Only the radars' yaws relative to each other: their mean error, which the Doppler
        # cannot tell from a lateral speed, is held at 0 (a prior without that direction).
        self._ekf.P[4 : 4 + m, 4 : 4 + m] = self.config.mounting_yaw_std_rad**2 * (np.eye(m) - np.full((m, m), 1.0 / m))
        if self._bias is not None:
            self._ekf.P[self._bias, self._bias] = self.config.systematic_yaw_rate_std_radps**2
        if self._yaw_acc is not None:
            self._ekf.P[self._yaw_acc, self._yaw_acc] = self._yaw_acceleration_std() ** 2
        self._time: float | None = None
        self._last_accepted: float | None = None

    def _reset_twist(self) -> None:
        """Forget the twist (keep what was learned of D)."""
        cfg = self.config
        self._ekf.x[:3, 0] = 0.0
        self._ekf.P[:3, :] = 0.0
        self._ekf.P[:, :3] = 0.0
        self._ekf.P[:3, :3] = np.diag(np.square(cfg.initial_std))
        if self._yaw_acc is not None:
            j = self._yaw_acc
            self._ekf.x[j, 0] = 0.0
            self._ekf.P[j, :] = 0.0
            self._ekf.P[:, j] = 0.0
            self._ekf.P[j, j] = self._yaw_acceleration_std() ** 2

    def _predict(self, t: float) -> None:
        cfg = self.config
        if self._time is None:
            self._time = t
            return
        dt = t - self._time
        if dt < 0:
            raise DataFormatError(
                f"PlanarTwistFilter: scans must come in time order; got {t:.6f} s after {self._time:.6f} s"
            )
        decay = math.exp(-dt / cfg.lateral_correlation_s)
        n = self._ekf.x.shape[0]
        f = np.eye(n)
        f[1, 1] = decay
        q = np.zeros((n, n))
        q[0, 0] = cfg.speed_noise * dt
        q[1, 1] = self._lateral_variance() * (1 - decay**2)
        if self._yaw_acc is None:
            q[2, 2] = cfg.yaw_rate_noise * dt
        else:
            j, tau = self._yaw_acc, cfg.yaw_acceleration_correlation_s
            decay_a = math.exp(-dt / tau)
            f[2, j] = tau * (1 - decay_a)
            f[j, j] = decay_a
            # The exact discretisation of the Ornstein-Uhlenbeck acceleration and its integral
            # (white jerk of density qc; u = dt / tau).
            sigma = self._yaw_acceleration_std()
            qc = 2 * sigma**2 / tau
            u, one, two = dt / tau, 1 - decay_a, 1 - decay_a**2
            q[2, 2] = qc * tau**3 * (u - 2 * one + two / 2)
            q[2, j] = q[j, 2] = qc * tau**2 * (one - two / 2)
            q[j, j] = qc * tau / 2 * two
        if self._bias is not None:
            bias_decay = math.exp(-dt / cfg.systematic_correlation_s)
            f[self._bias, self._bias] = bias_decay
            q[self._bias, self._bias] = cfg.systematic_yaw_rate_std_radps**2 * (1 - bias_decay**2)
        self._ekf.F, self._ekf.Q = f, q
        self._ekf.predict()
        self._time = t
        if self._last_accepted is not None and t - self._last_accepted > cfg.reset_after_s:
            self._reset_twist()
            self._last_accepted = None

    def _yaw_acceleration_std(self) -> float:
        """The yaw acceleration's stationary standard deviation [rad/s^2]."""
        cfg = self.config
        return float(cfg.yaw_acceleration_std_radps2)

    def _lateral_variance(self) -> float:
        """Stationary variance of ``v_y'`` [(m/s)^2]: the vehicle's lateral statement's, at the
        current forward speed and yaw rate."""
        _, std = self.config.vehicle.lateral(float(self._ekf.x[0, 0]), float(self._ekf.x[2, 0]))
        return std**2

    def _h(self, x: NDArray[np.float64], sid: int) -> NDArray[np.float64]:
        """The radar's velocity in its frame predicted from the state (2, 1)."""
        vx, vy, w, d = (float(v) for v in x[:4, 0])
        seen = w if self._bias is None else w + float(x[self._bias, 0])  # the yaw rate the Doppler sees
        m = self.mountings[sid]
        car = np.array([vx - seen * m.y_m, vy - d * vx * abs(vx) * w + seen * m.x_m])
        return (_rotation_t(m.yaw_rad + float(x[self._slot[sid], 0])) @ car).reshape(2, 1)

    def _jacobian(self, x: NDArray[np.float64], sid: int) -> NDArray[np.float64]:
        """(2, n) d h / d state."""
        vx, vy, w, d = (float(v) for v in x[:4, 0])
        seen = w if self._bias is None else w + float(x[self._bias, 0])
        m = self.mountings[sid]
        yaw = m.yaw_rad + float(x[self._slot[sid], 0])
        car_jac = np.array([
            [1.0, 0.0, -m.y_m, 0.0],
            [-2.0 * d * abs(vx) * w, 1.0, m.x_m - d * vx * abs(vx), -vx * abs(vx) * w],
        ])
        car = np.array([vx - seen * m.y_m, vy - d * vx * abs(vx) * w + seen * m.x_m])
        c, s = math.cos(yaw), math.sin(yaw)
        out = np.zeros((2, x.shape[0]))
        out[:, :4] = _rotation_t(yaw) @ car_jac
        if self._bias is not None:
            out[:, self._bias] = _rotation_t(yaw) @ np.array([-m.y_m, m.x_m])
        out[:, self._slot[sid]] = np.array([[-s, c], [-c, -s]]) @ car  # d R(yaw)^T / d yaw
        return out

    @property
    def mounting_yaw_errors(self) -> dict[int, tuple[float, float]]:
        """Each radar's estimated mounting-yaw error and its standard deviation [rad]."""
        return {
            sid: (float(self._ekf.x[k, 0]), math.sqrt(max(float(self._ekf.P[k, k]), 0.0)))
            for sid, k in self._slot.items()
        }

    @property
    def doppler_yaw_rate_bias(self) -> tuple[float, float]:
        """The Doppler's current yaw-rate error ``b`` and its standard deviation [rad/s]; without
        registrations ``(0, systematic_yaw_rate_std_radps)``, its prior."""
        if self._bias is None:
            return 0.0, float(self.config.systematic_yaw_rate_std_radps)
        return float(self._ekf.x[self._bias, 0]), math.sqrt(max(float(self._ekf.P[self._bias, self._bias]), 0.0))

    def update_yaw_rate(self, measured: YawRateMeasurement) -> tuple[bool, float]:
        """Update with a registration's mean yaw rate since the radar's previous scan.

        The measurement is the yaw rate ``omega`` itself, free of the Doppler's error ``b``:
        its mean over the interval ``dt`` ending now, ``omega - alpha dt / 2`` with the yaw
        acceleration ``alpha`` as a state (the default), ``omega`` without it. Returns whether it was accepted and its normalised innovation
        squared; a measurement beyond the chi-square(1) gate is rejected, and so is any before
        the twist has been initialised by a scan.
        """
        sid = measured.sensor_id
        if sid not in self.mountings:
            raise DataFormatError(
                f"PlanarTwistFilter: no mounting for sensor {sid}; known: {sorted(self.mountings)}"
            )
        if not self.registrations:
            raise ConfigError("PlanarTwistFilter.update_yaw_rate: the filter was made without registrations=True")
        if self._last_accepted is None or not math.isfinite(measured.yaw_rate_radps) or not measured.std_radps > 0:
            return False, math.nan
        self._predict(float(measured.time_s))
        n = self._ekf.x.shape[0]
        h = np.zeros((1, n))
        h[0, 2] = 1.0
        if self._yaw_acc is not None:
            h[0, self._yaw_acc] = -0.5 * measured.interval_s
        x, p = self._ekf.x, self._ekf.P
        innovation = measured.yaw_rate_radps - float((h @ x)[0, 0])
        s = float((h @ p @ h.T)[0, 0]) + measured.std_radps**2
        nis = innovation**2 / s
        if nis > self._gate_1:
            return False, nis
        gain = p @ h.T / s
        self._ekf.x = x + gain * innovation
        joseph = np.eye(n) - gain @ h
        self._ekf.P = joseph @ p @ joseph.T + measured.std_radps**2 * (gain @ gain.T)
        self._ekf.P = (self._ekf.P + self._ekf.P.T) / 2
        return True, nis

    def update(self, measured: ScanVelocity) -> TwistUpdate:
        """Predict to the scan's time and update with its velocity (if valid and within the gate)."""
        sid = measured.sensor_id
        if sid not in self.mountings:
            raise DataFormatError(
                f"PlanarTwistFilter: no mounting for sensor {sid}; known: {sorted(self.mountings)}"
            )
        self._predict(float(measured.time_s))
        nis, accepted = math.nan, False
        if measured.valid:
            x = self._ekf.x
            z = measured.velocity_mps.reshape(2, 1)
            h = self._jacobian(x, sid)
            innovation = z - self._h(x, sid)
            s = h @ self._ekf.P @ h.T + measured.covariance
            nis = float((innovation.T @ np.linalg.solve(s, innovation))[0, 0])
            if self._last_accepted is None or nis <= self._gate:
                self._ekf.update(
                    z, lambda state: self._jacobian(state, sid), lambda state: self._h(state, sid),
                    R=measured.covariance,
                )
                self._ekf.P = (self._ekf.P + self._ekf.P.T) / 2
                accepted = True
                self._last_accepted = float(measured.time_s)
        twist, cov, short, persistent = self._twist()
        d, d_var = float(self._ekf.x[3, 0]), float(self._ekf.P[3, 3])
        return TwistUpdate(
            float(measured.time_s), twist, cov, measured, accepted, nis, (d, math.sqrt(max(d_var, 0.0))),
            short_term_covariance=short, persistent_yaw_rate_std=persistent,
        )

    def _twist(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float | None]:
        """The twist ``(v_x, v_y, omega)`` (the slip put back), its covariance, the covariance of
        its short-term error and the persistent yaw-rate error's standard deviation
        (:class:`TwistUpdate`)."""
        vx, vy, w, d = (float(v) for v in self._ekf.x[:4, 0])
        n = self._ekf.x.shape[0]
        jac = np.zeros((3, n))
        jac[0, 0] = 1.0
        jac[1, :4] = [-2.0 * d * abs(vx) * w, 1.0, -d * vx * abs(vx), -vx * abs(vx) * w]
        jac[2, 2] = 1.0
        twist = np.array([vx, vy - d * vx * abs(vx) * w, w])
        cov = jac @ self._ekf.P @ jac.T
        cov = (cov + cov.T) / 2
        if self._bias is None:
            return twist, cov, cov, None
        # The yaw rate's error regressed on b's: the part that persists as b does.
        p_bb = float(self._ekf.P[self._bias, self._bias])
        along = jac @ self._ekf.P[:, self._bias] / max(p_bb, 1e-30)  # (3,) error per unit error of b
        persistent = p_bb * np.outer(along, along)
        short = cov - persistent
        return twist, cov, (short + short.T) / 2, math.sqrt(max(persistent[2, 2], 0.0))

    def state_update(self, previous: TwistUpdate, registration: YawRateMeasurement, accepted: bool) -> TwistUpdate:
        """``previous`` (the scan's update) with the filter's twist after a registration."""
        twist, cov, short, persistent = self._twist()
        return replace(
            previous, twist=twist, covariance=cov, short_term_covariance=short,
            persistent_yaw_rate_std=persistent, registration=registration, registration_accepted=accepted,
        )


def integrate_planar(pose: NDArray[np.float64], twist: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
    """Planar pose (x, y, yaw) after moving with a constant body twist (v_x, v_y, omega) for dt
    (the SE(2) exponential; the RadarScenes loader's arc, :func:`radar_odom.scenes.radarscenes._arc`)."""
    from radar_odom.scenes.radarscenes import _arc

    x, y, yaw = _arc(*(np.float64(v) for v in pose), *(np.float64(v) for v in twist), np.float64(dt))
    return np.array([x, y, yaw], dtype=np.float64)


def _pose_jacobians(pose: NDArray[np.float64], twist: NDArray[np.float64], dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """First-order Jacobians of :func:`integrate_planar` in the pose and in the twist (numeric)."""
    base = integrate_planar(pose, twist, dt)
    jp, jt = np.zeros((3, 3)), np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-6
        jp[:, i] = (integrate_planar(pose + d, twist, dt) - base) / 1e-6
        jt[:, i] = (integrate_planar(pose, twist + d, dt) - base) / 1e-6
    return jp, jt


@dataclass
class OdometryRecord:
    """What :func:`run_planar_odometry` yields for each scan."""

    update: TwistUpdate
    pose: NDArray[np.float64]
    """(3,) planar pose (x [m], y [m], yaw [rad]) of the vehicle at the scan's time."""
    pose_covariance: NDArray[np.float64]
    """(3, 3) its first-order covariance: the filter's twist covariance each step, plus the
    systematic twist errors of :class:`FilterConfig` carried from step to step."""


def _short_term(update: TwistUpdate) -> NDArray[np.float64]:
    return update.covariance if update.short_term_covariance is None else update.short_term_covariance


def run_planar_odometry(
    scans: Iterable[Scan],
    mountings: Mapping[int, Mounting],
    scan_config: ScanVelocityConfig | None = None,
    filter_config: FilterConfig | None = None,
    initial_pose: NDArray[np.float64] | None = None,
    twist_filter: PlanarTwistFilter | None = None,
    registration: RegistrationConfig | None | str = "auto",
) -> Iterator[OdometryRecord]:
    """Online odometry over a stream of scans: one record per scan, each from the past only.

    ``twist_filter``: a filter to use (its state, e.g. the mounting yaws it learns, can be read
    afterwards); default a new one from ``mountings`` and ``filter_config``.
    ``registration``: how each scan's static points are registered against its radar's
    previous scan for a yaw-rate measurement (:mod:`radar_odom.scan_registration`); None: the
    Doppler alone; ``"auto"`` (default): ``RegistrationConfig()``, unless a ``twist_filter``
    made without registrations is given, then None."""
    if isinstance(registration, str):
        if registration != "auto":
            raise ConfigError(
                f"run_planar_odometry: registration must be a RegistrationConfig, None or 'auto', got {registration!r}"
            )
        if twist_filter is not None and not twist_filter.registrations:
            import warnings

            warnings.warn(
                "run_planar_odometry: the given twist filter was made without registrations=True, so the "
                "Doppler alone runs; make it with PlanarTwistFilter(..., registrations=True) for the "
                "registrations' yaw rate, or pass registration=None to say so",
                stacklevel=2,
            )
            registration = None
        else:
            registration = RegistrationConfig()
    elif registration is not None and not isinstance(registration, RegistrationConfig):
        raise ConfigError(
            f"run_planar_odometry: registration must be a RegistrationConfig, None or 'auto', got {type(registration).__name__}"
        )
    filt = twist_filter if twist_filter is not None else PlanarTwistFilter(
        mountings, filter_config, registrations=registration is not None
    )
    if filt.registrations != (registration is not None):
        raise ConfigError(
            f"run_planar_odometry: registration is {'None' if registration is None else 'on'} but the twist filter "
            f"was made with registrations={filt.registrations}; make it with "
            f"PlanarTwistFilter(..., registrations={registration is not None}), or pass "
            f"registration={'RegistrationConfig()' if registration is None else 'None'}"
        )
    cfg = filt.config
    register = None
    if registration is not None:
        register = ScanRegistration(registration, (scan_config or ScanVelocityConfig()).azimuth_scale_std)
    pose = np.zeros(3) if initial_pose is None else np.asarray(initial_pose, dtype=np.float64).copy()
    # Error state (x, y, yaw, systematic speed error, systematic yaw-rate error).
    cov = np.zeros((5, 5))
    sys_var = np.array([cfg.systematic_speed_std_mps, cfg.systematic_yaw_rate_std_radps]) ** 2
    cov[3:, 3:] = np.diag(sys_var)
    lever = max(float(np.mean([abs(m.x_m) for m in filt.mountings.values()])), 0.5)
    prev: TwistUpdate | None = None
    for scan in scans:
        measured = scan_velocity(scan, scan_config)
        upd = filt.update(measured)
        if register is not None:
            # Only a scan the filter accepted gives static points; its own velocity and the
            # filter's yaw rate predict the motion since the radar's previous scan.
            static = measured.static if upd.accepted else None
            yaw = register.measure(scan, static, measured.velocity_mps, float(upd.twist[2]), measured.covariance)
            if yaw is not None:
                used, _ = filt.update_yaw_rate(yaw)
                upd = filt.state_update(upd, yaw, used)
        if prev is not None:
            dt = upd.time_s - prev.time_s
            twist = 0.5 * (prev.twist + upd.twist)
            jp, jt = _pose_jacobians(pose, twist, dt)
            pose = integrate_planar(pose, twist, dt)
            decay = math.exp(-dt / cfg.systematic_correlation_s)
            f = np.zeros((5, 5))
            f[:3, :3], f[:3, 3], f[:3, 4] = jp, jt[:, 0], jt[:, 2]
            f[3, 3] = f[4, 4] = decay
            q = np.zeros((5, 5))
            # The twist error is correlated over twist_error_correlation_s: over a step dt the
            # pose gains 2 tau / dt times what independent errors per step would give.
            spread = max(2.0 * cfg.twist_error_correlation_s / dt, 1.0) if dt > 0 else 0.0
            short = 0.5 * (_short_term(prev) + _short_term(upd))
            q[:3, :3] = spread * jt @ short @ jt.T
            slip = cfg.vehicle.slip_compliance_std_rad_per_mps2 * twist[0] ** 2 * abs(twist[2]) / lever
            # The yaw rate's persistent error: the stated one, or with registrations the part
            # that follows the Doppler's slowly varying error b. The compliance's uncertainty
            # biases the Doppler's yaw rate in turns: stated without registrations, inside b
            # (the Doppler's error the registrations separate) with them.
            if upd.persistent_yaw_rate_std is None:
                persistent = sys_var[1] + slip**2
            else:
                persistent = upd.persistent_yaw_rate_std**2
            target = np.array([sys_var[0], persistent])
            q[3:, 3:] = np.diag(target * (1 - decay**2))
            cov = f @ cov @ f.T + q
            cov = (cov + cov.T) / 2
        prev = upd
        yield OdometryRecord(upd, pose.copy(), cov[:3, :3].copy())


__all__ += ["OdometryRecord", "measurement_matrix", "run_planar_odometry"]

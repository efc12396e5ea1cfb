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
``H = [0, I]``. Components the step does not observe (variance >= :data:`OBSERVED_VARIANCE_LIMIT`,
e.g. the rotation of a Doppler-only estimate without a prior) are marginalised: the update
uses the observed sub-vector ``z_o``, ``H_o``, ``Sigma_oo`` only.

Innovation gate: with ``y = z_o - h_o(x)`` and ``S = H_o P H_o^T + Sigma_oo`` the normalised
innovation squared ``d^2 = y^T S^-1 y`` is chi-square with ``dim(z_o)`` degrees of freedom
when the measurement fits the model; a step with ``d^2 > chi2.ppf(gate_probability, dim(z_o))``
is rejected (predicted only).

Reset: after the update the estimate ``delta_hat`` is folded into the nominal pose,
``T <- T exp(delta_hat^)``. The true pose ``T exp(delta^)`` with ``delta = delta_hat + e``
is ``T exp(delta_hat^) exp(delta'^)`` with, to first order, ``delta' = J_r(delta_hat) e``, so the
covariance becomes ``G P G^T`` with the reset Jacobian ``G = diag(J_r(delta_hat), I)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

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

__all__ = [
    "TwistEkf",
    "EkfBackend",
    "GateResult",
    "OBSERVED_VARIANCE_LIMIT",
    "ekf_transition_jacobian",
    "ekf_measurement_jacobian",
    "ekf_measurement",
    "ekf_reset_jacobian",
    "observed_components",
    "innovation_gate",
]

STATE_DIM = 12
"""Error state: pose perturbation (6) and body twist (6)."""
MEAS_DIM = 6
"""Measurement: body twist (6)."""
_INITIAL_TWIST_VARIANCE = 1e4
"""Prior variance of the twist before the first measurement [SI^2] (uninformative)."""
OBSERVED_VARIANCE_LIMIT = 1e4
"""A measured component with a variance at or above this [SI^2] counts as not observed and is
left out of the update (estimators report unobserved components with 1e6,
:data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE`)."""


@dataclass(frozen=True)
class GateResult:
    """The outcome of one innovation gate."""

    nis: float
    """Normalised innovation squared ``y^T S^-1 y`` (dimensionless)."""
    dof: int
    """Degrees of freedom: the number of observed components."""
    threshold: float
    """``chi2.ppf(gate_probability, dof)``; ``inf`` when the gate is off."""

    @property
    def accepted(self) -> bool:
        """True when there was something to test (``dof > 0``) and ``nis <= threshold``:
        the measurement is applied."""
        return bool(self.dof > 0 and self.nis <= self.threshold)

    @property
    def rejected(self) -> bool:
        """True when the measurement observed something but failed the gate (an outlier)."""
        return bool(self.dof > 0 and self.nis > self.threshold)


def observed_components(covariance: ArrayLike) -> NDArray[np.intp]:
    """Indices of the components a measurement observes: variance below :data:`OBSERVED_VARIANCE_LIMIT`.

    Parameters
    ----------
    covariance : (m, m) array
        Measurement covariance [SI^2].

    Returns
    -------
    (k,) int array
        Indices ``i`` with ``covariance[i, i] < OBSERVED_VARIANCE_LIMIT`` (finite), increasing.
    """
    var = np.diag(np.asarray(covariance, dtype=np.float64))
    return np.flatnonzero(np.isfinite(var) & (var < OBSERVED_VARIANCE_LIMIT))


def innovation_gate(innovation: ArrayLike, innovation_covariance: ArrayLike, probability: float | None) -> GateResult:
    """Chi-square test of an innovation against its covariance.

    Parameters
    ----------
    innovation : (k,) array
        ``y = z - h(x)`` over the observed components [SI].
    innovation_covariance : (k, k) array
        ``S = H P H^T + R``, symmetric positive definite [SI^2].
    probability : float or None
        Gate probability in (0, 1) (:attr:`~radar_odom.fusion.base.FusionConfig.gate_probability`);
        None accepts every innovation.

    Returns
    -------
    GateResult
        ``nis = y^T S^-1 y``, ``dof = k`` and the threshold ``chi2.ppf(probability, k)``.

    Raises
    ------
    ConfigError
        If ``probability`` is not None and not in (0, 1), or the shapes do not match.
    """
    y = np.asarray(innovation, dtype=np.float64).reshape(-1)
    s = np.asarray(innovation_covariance, dtype=np.float64)
    if s.shape != (y.size, y.size):
        raise ConfigError(f"innovation_gate: expected S of shape ({y.size}, {y.size}), got {s.shape}")
    if probability is not None and not 0.0 < probability < 1.0:
        raise ConfigError(f"innovation_gate: expected a probability in (0, 1) or None, got {probability!r}")
    if y.size == 0:
        return GateResult(0.0, 0, float("inf"))
    d = np.sqrt(np.diag(s))  # Jacobi scaling: variances may span many decades
    nis = float(y / d @ np.linalg.solve(s / np.outer(d, d), y / d))
    threshold = float("inf") if probability is None else float(chi2.ppf(probability, y.size))
    return GateResult(nis, int(y.size), threshold)


def inflation_to_gate(
    innovation: ArrayLike, predicted_covariance: ArrayLike, measurement_covariance: ArrayLike, threshold: float
) -> float:
    """The factor ``a >= 1`` on the measurement covariance that puts an innovation on the gate.

    Parameters
    ----------
    innovation : (k,) array
        ``y = z - h(x)``.
    predicted_covariance : (k, k) array
        ``H P H^T``.
    measurement_covariance : (k, k) array
        ``R``.
    threshold : float
        The gate, ``chi2.ppf(p, k)``.

    Returns
    -------
    float
        ``a`` with ``y^T (H P H^T + a R)^-1 y = threshold`` (bisection in ``log a``; 1 when the
        innovation already passes, the largest tried, 1e12, when even that does not suffice).
    """
    y = np.asarray(innovation, dtype=np.float64).reshape(-1)
    hph = np.asarray(predicted_covariance, dtype=np.float64)
    r = np.asarray(measurement_covariance, dtype=np.float64)

    def nis(a: float) -> float:
        return innovation_gate(y, hph + a * r, None).nis

    if nis(1.0) <= threshold:
        return 1.0
    lo, hi = 0.0, 12.0 * np.log(10.0)
    if nis(float(np.exp(hi))) > threshold:
        return float(np.exp(hi))
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if nis(float(np.exp(mid))) > threshold else (lo, mid)
    return float(np.exp(hi))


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


def ekf_reset_jacobian(delta: ArrayLike) -> NDArray[np.float64]:
    """(12, 12) Jacobian ``G`` of the error reset after folding ``delta`` into the nominal pose.

    Parameters
    ----------
    delta : (6,) array
        Estimated pose perturbation ``delta_hat`` (translation [m], rotation [rad]) that is
        moved into the nominal pose, ``T <- T exp(delta_hat^)``.

    Returns
    -------
    (12, 12) array
        ``G = diag(J_r(delta_hat), I)``: the new error is ``G`` times (old error - delta_hat)
        to first order, so the covariance becomes ``G P G^T``.

    Notes
    -----
    ``T exp((delta_hat + e)^) = T exp(delta_hat^) exp((J_r(delta_hat) e)^) + O(|e|^2)``
    (the right Jacobian of :func:`~radar_odom.fusion.base.se3_right_jacobian`); the twist
    part of the state is a vector and resets with the identity.
    """
    g = np.eye(STATE_DIM)
    g[:6, :6] = se3_right_jacobian(np.asarray(delta, dtype=np.float64))
    return g


class _ErrorStateEkf(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF whose state prediction is done outside (the nominal pose moves, delta stays 0)."""

    def predict_x(self, u: Any = 0) -> None:
        return None


class TwistEkf:
    """A small typed wrapper around filterpy's ExtendedKalmanFilter for pose and twist.

    Parameters
    ----------
    initial_pose : (4, 4) array
        Body pose at the start.
    initial_pose_std : float
        Prior standard deviation of the pose perturbation [m, rad].
    twist_psd : (6,) array
        Power spectral density of the twist random walk [SI^2 / s].
    gate_probability : float, optional
        Innovation gate (see the module notes); None turns the gate off.

    Raises
    ------
    ConfigError
        If ``twist_psd`` is not 6 positive values, ``gate_probability`` is not in (0, 1) or
        ``initial_pose`` is not a rigid transform.
    """

    def __init__(
        self,
        initial_pose: ArrayLike,
        initial_pose_std: float,
        twist_psd: ArrayLike,
        gate_probability: float | None = None,
    ) -> None:
        q = np.asarray(twist_psd, dtype=np.float64)
        if q.shape != (6,) or np.any(q <= 0):
            raise ConfigError(f"TwistEkf.twist_psd: expected 6 positive values, got {q!r}")
        if gate_probability is not None and not 0.0 < gate_probability < 1.0:
            raise ConfigError(f"TwistEkf.gate_probability: expected in (0, 1) or None, got {gate_probability!r}")
        self._q = q
        self.gate_probability = gate_probability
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

    def update(self, twist: ArrayLike, covariance: ArrayLike) -> GateResult:
        """Correct with a measured body twist (6,) and its covariance (6, 6), if it passes the gate.

        Only the observed components (:func:`observed_components`) enter; the measurement is
        applied when its normalised innovation squared passes the gate, and the estimated
        pose perturbation is then folded into the nominal pose with the reset Jacobian.

        Parameters
        ----------
        twist : (6,) array
            Measured body twist (v [m/s], omega [rad/s]).
        covariance : (6, 6) array
            Its covariance [(m/s)^2, (rad/s)^2].

        Returns
        -------
        GateResult
            The gate's verdict; unless ``accepted`` the filter is left unchanged (``rejected``:
            an outlier; ``dof = 0``: nothing observed).
        """
        obs = observed_components(covariance)
        z = np.asarray(twist, dtype=np.float64).reshape(MEAS_DIM)[obs].reshape(-1, 1)
        r = np.asarray(covariance, dtype=np.float64)[np.ix_(obs, obs)]
        h = ekf_measurement_jacobian(self._kf.x)[obs]
        y = z - ekf_measurement(self._kf.x)[obs].reshape(-1, 1)
        gate = innovation_gate(y, h @ self._kf.P @ h.T + r, self.gate_probability)
        if gate.dof == 0:
            return gate
        if gate.rejected:
            # Down-weighted to the gate's edge rather than dropped: the covariance is inflated
            # until the innovation sits exactly at the threshold, so a wild measurement moves
            # the state by no more than a borderline one, and a good measurement whose claimed
            # covariance is too small still counts.
            r = r * inflation_to_gate(y, h @ self._kf.P @ h.T, r, gate.threshold)
        self._kf.update(z, lambda x: ekf_measurement_jacobian(x)[obs],
                        lambda x: ekf_measurement(x)[obs].reshape(-1, 1), R=r)
        delta = self._kf.x[:6, 0].copy()
        self._pose = self._pose @ se3_exp(delta)  # fold the error into the nominal pose
        g = ekf_reset_jacobian(delta)
        p = g @ self._kf.P @ g.T
        self._kf.P = (p + p.T) / 2
        self._kf.x[:6, 0] = 0.0
        return gate


@register_backend("ekf")
class EkfBackend:
    """Fusion back end around :class:`TwistEkf`: per step, update with the twist, then predict.

    Bridged steps (invalid estimates) are fed with their inflated covariance, so the filter
    coasts at nearly constant velocity through them. Every step's twist passes the innovation
    gate first (see the module notes); a rejected step is predicted only and its index is
    kept in :attr:`rejected_steps`.

    Parameters
    ----------
    initial_pose : (4, 4) array, optional
        Body pose at the first boundary; identity when None.
    config : FusionConfig, optional
        ``initial_pose_std``, the twist random-walk densities and ``gate_probability`` are used.
    gate : bool
        Apply the innovation gate (default); False applies every step (for comparisons).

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

    def __init__(self, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None, gate: bool = True) -> None:
        self.config = config or FusionConfig()
        pose0 = as_pose("initial_pose", initial_pose)
        self.filter = TwistEkf(
            pose0, self.config.initial_pose_std, self.config.twist_psd,
            self.config.gate_probability if gate else None,
        )
        self.rejected_steps: list[int] = []
        """Indices (0-based, in the order fed to :meth:`add`) of the steps the gate rejected."""
        self.gates: list[GateResult] = []
        """The gate's verdict on every step so far (normalised innovation squared, dof, threshold)."""
        self._poses = [pose0]
        self._covs = [self.filter.covariance[:6, :6]]
        self._times: list[float] = []
        self._bridged = [False]

    def add(self, step: RadarStep) -> PoseEstimate:
        """One filter cycle for the interval.

        Parameters
        ----------
        step : RadarStep
            Its twist [m/s, rad/s] and covariance update the filter (if they pass the gate),
            which then predicts over ``step.dt_s`` [s].

        Returns
        -------
        PoseEstimate
            The predicted pose at ``step.t_end_s`` with its covariance.
        """
        if not self._times:
            self._times.append(step.t_start_s)
        gate = self.filter.update(step.twist, step.covariance)
        if gate.rejected:
            self.rejected_steps.append(len(self.gates))
        self.gates.append(gate)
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

"""GTSAM factor graphs over body poses: radar factors, a constant-twist motion prior, batch
smoothing (Levenberg-Marquardt) and incremental estimation (iSAM2).

Graph
-----
One Pose3 variable ``X_k`` per update boundary (see :mod:`radar_odom.fusion.base`).

* Prior on ``X_0`` (the initial pose).
* Radar ego-motion factor per step: a ``BetweenFactorPose3`` on ``(X_k, X_{k+1})`` with the
  measured relative pose ``Expmap([omega, v] dt)`` and covariance ``P Sigma P^T dt^2`` (``P``
  swaps our (v, omega) into GTSAM's (omega, v)); optionally robust (Huber, Cauchy).
* Constant-twist motion prior per pair of steps: a CustomFactor on ``(X_{k-1}, X_k, X_{k+1})``,
  error ``Log(X_{k-1}^-1 X_k) / dt_{k-1} - Log(X_k^-1 X_{k+1}) / dt_k`` with covariance
  ``diag(q) (dt_{k-1} + dt_k) / 2`` (the twist performs a random walk). Without it a chain of
  between factors has the dead-reckoning solution; with it the smoother averages the white
  noise of consecutive twists (it cannot remove the drift of integrated white noise).
* The vehicle model (``FusionConfig.vehicle``) is not a factor here: it is fused once with
  each radar estimate before the step reaches the graph (:class:`~radar_odom.fusion.base.StepBuilder`).

A bridged step (invalid estimate) enters with its inflated covariance.

Factors are plain error functions bound with :func:`functools.partial` that fill their
Jacobians only when asked (gtsam ``python/gtsam/examples/CustomFactorExample.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, ClassVar

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import EstimationError
from radar_odom.fusion.base import FusionConfig, PoseEstimate, RadarStep, as_pose, register_backend
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.motion import hat

__all__ = [
    "SWAP",
    "to_gtsam_twist",
    "error_body_velocity",
    "error_constant_twist",
    "radar_between_factor",
    "constant_twist_factor",
    "body_velocity_factor",
    "GraphBatch",
    "GraphIsam2",
]

SWAP = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
"""(6, 6) permutation between our twist order (v, omega) and GTSAM's Pose3 tangent (omega, v); its own inverse."""
_POSE_VARIANCE_FLOOR = 1e-14
"""Variance added to every relative-pose covariance [m^2, rad^2]."""
_LM_MAX_ITERATIONS = 100
_LM_RELATIVE_TOL = 1e-12
_ISAM2_RELINEARIZE_THRESHOLD = 1e-5
"""Relinearise a pose once its update exceeds this [m, rad]. Small enough that the robust (Huber)
weights and Jacobians follow the solution: with 1e-3 the smoothed solution stalled centimetres
from the batch optimum on a 400-frame drive (an experiment not kept in the repository);
``evaluation/fusion_checks.py`` prints the gap of the stored runs at 1e-5."""


def X(k: int) -> int:
    """Key of the pose at boundary ``k``.

    Parameters
    ----------
    k : int
        Boundary index, 0 .. N.

    Returns
    -------
    int
        GTSAM key ``symbol('x', k)``.
    """
    return int(gtsam.symbol("x", k))


def to_gtsam_twist(twist: ArrayLike) -> NDArray[np.float64]:
    """(6,) GTSAM (omega, v) ordering of a (v, omega) twist (or back).

    Parameters
    ----------
    twist : (6,) array
        Twist (v [m/s], omega [rad/s]) or an increment [m, rad].

    Returns
    -------
    (6,) array
        ``SWAP @ twist``: (omega, v).
    """
    return SWAP @ np.asarray(twist, dtype=np.float64)


def to_gtsam_covariance(cov: ArrayLike) -> NDArray[np.float64]:
    """(6, 6) covariance reordered between (v, omega) and (omega, v).

    Parameters
    ----------
    cov : (6, 6) array
        Covariance in one ordering.

    Returns
    -------
    (6, 6) array
        ``SWAP @ cov @ SWAP.T``, the other ordering (same units).
    """
    return SWAP @ np.asarray(cov, dtype=np.float64) @ SWAP.T


def _noise(cov: NDArray[np.float64], config: FusionConfig, robust: bool) -> Any:
    base = gtsam.noiseModel.Gaussian.Covariance(cov)
    if not robust or config.robust == "none":
        return base
    loss = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}[config.robust]
    return gtsam.noiseModel.Robust.Create(loss.Create(config.robust_k), base)


def error_body_velocity(
    measured_mps: NDArray[np.float64], this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None
) -> NDArray[np.float64]:
    """Body-velocity factor on (Pose3 ``X``, world velocity ``V``): ``R^T V - v_measured`` (3,).

    Jacobians: ``[[R^T V]_x, 0]`` (3, 6) with respect to the pose (GTSAM right perturbation,
    (omega, v) order) and ``R^T`` (3, 3) with respect to ``V``.

    Parameters
    ----------
    measured_mps : (3,) array
        Measured body velocity [m/s] (bound with :func:`functools.partial`).
    this : gtsam.CustomFactor
        The factor being evaluated (gives its keys).
    values : gtsam.Values
        Current estimates of the variables.
    jacobians : list or None
        Filled with one Jacobian per key when not None (GTSAM asks only when linearising).

    Returns
    -------
    (3,) array
        Error ``R^T V - v_measured`` [m/s].
    """
    pose = values.atPose3(this.keys()[0])
    vel = values.atVector(this.keys()[1])
    rt = pose.rotation().matrix().T
    v_body = rt @ vel
    if jacobians is not None:
        h_pose = np.zeros((3, 6))
        h_pose[:, :3] = hat(v_body)  # d(R Exp(dθ))^T V / dθ = [R^T V]_x
        jacobians[0] = h_pose
        jacobians[1] = rt
    return v_body - measured_mps


def error_constant_twist(
    dt_s: tuple[float, float], this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None
) -> NDArray[np.float64]:
    """Constant-twist prior on three consecutive poses: difference of the mean twists (6,), GTSAM order.

    ``e = Log(X_0^-1 X_1) / dt_0 - Log(X_1^-1 X_2) / dt_1``; Jacobians by the chain rule
    through GTSAM's ``between`` and ``Logmap`` derivatives.

    Parameters
    ----------
    dt_s : (float, float)
        Lengths ``dt_0``, ``dt_1`` of the two intervals [s] (bound with :func:`functools.partial`).
    this : gtsam.CustomFactor
        The factor being evaluated (gives its keys).
    values : gtsam.Values
        Current estimates of the variables.
    jacobians : list or None
        Filled with one Jacobian per key when not None (GTSAM asks only when linearising).

    Returns
    -------
    (6,) array
        Error (omega [rad/s], v [m/s]) in GTSAM order.
    """
    keys = this.keys()
    x0, x1, x2 = (values.atPose3(k) for k in keys)
    ha0, hb1, ha1, hb2, hl1, hl2 = (np.zeros((6, 6), order="F") for _ in range(6))
    d1 = x0.between(x1, ha0, hb1)
    d2 = x1.between(x2, ha1, hb2)
    l1 = gtsam.Pose3.Logmap(d1, hl1)
    l2 = gtsam.Pose3.Logmap(d2, hl2)
    if jacobians is not None:
        jacobians[0] = hl1 @ ha0 / dt_s[0]
        jacobians[1] = hl1 @ hb1 / dt_s[0] - hl2 @ ha1 / dt_s[1]
        jacobians[2] = -hl2 @ hb2 / dt_s[1]
    return l1 / dt_s[0] - l2 / dt_s[1]


def radar_between_factor(k0: int, k1: int, step: RadarStep, config: FusionConfig) -> gtsam.BetweenFactorPose3:
    """Radar ego-motion factor: relative pose ``Expmap([omega, v] dt)`` with ``dt^2``-scaled covariance.

    Parameters
    ----------
    k0, k1 : int
        Keys of the poses at the step's start and end.
    step : RadarStep
        Body twist [m/s, rad/s], its covariance and length ``dt_s`` [s].
    config : FusionConfig
        Gives the robust loss (``robust``, ``robust_k``).

    Returns
    -------
    gtsam.BetweenFactorPose3
        Measured relative pose with covariance ``P Sigma P^T dt^2`` [rad^2, m^2] (plus a
        floor of 1e-14).
    """
    measured = gtsam.Pose3.Expmap(to_gtsam_twist(step.twist) * step.dt_s)
    cov = to_gtsam_covariance(step.covariance) * step.dt_s**2 + _POSE_VARIANCE_FLOOR * np.eye(6)
    return gtsam.BetweenFactorPose3(k0, k1, measured, _noise(cov, config, robust=True))


def constant_twist_factor(keys: tuple[int, int, int], dt_s: tuple[float, float], config: FusionConfig) -> gtsam.CustomFactor:
    """The motion prior on three consecutive poses (see :func:`error_constant_twist`).

    Parameters
    ----------
    keys : (int, int, int)
        Keys of ``X_{k-1}``, ``X_k``, ``X_{k+1}``.
    dt_s : (float, float)
        Lengths of the two intervals [s].
    config : FusionConfig
        Gives the twist random-walk densities ``twist_psd``.

    Returns
    -------
    gtsam.CustomFactor
        With standard deviations ``sqrt(q (dt_0 + dt_1) / 2)`` [rad/s, m/s].
    """
    sigmas = np.sqrt(SWAP @ config.twist_psd * (dt_s[0] + dt_s[1]) / 2)
    return gtsam.CustomFactor(
        gtsam.noiseModel.Diagonal.Sigmas(sigmas), list(keys), partial(error_constant_twist, (float(dt_s[0]), float(dt_s[1])))
    )


def body_velocity_factor(
    pose_key: int, vel_key: int, v_body_mps: ArrayLike, covariance: ArrayLike, config: FusionConfig
) -> gtsam.CustomFactor:
    """Body-velocity factor (see :func:`error_body_velocity`) with a (3, 3) covariance.

    Parameters
    ----------
    pose_key : int
        Key of the Pose3.
    vel_key : int
        Key of the world-frame velocity (Vector3).
    v_body_mps : (3,) array
        Measured body velocity [m/s].
    covariance : (3, 3) array
        Its covariance [(m/s)^2].
    config : FusionConfig
        Gives the robust loss.

    Returns
    -------
    gtsam.CustomFactor
    """
    noise = _noise(np.asarray(covariance, dtype=np.float64), config, robust=True)
    return gtsam.CustomFactor(
        noise, [pose_key, vel_key], partial(error_body_velocity, np.asarray(v_body_mps, dtype=np.float64).copy())
    )


def pose_prior(key: int, pose: NDArray[np.float64], config: FusionConfig) -> gtsam.PriorFactorPose3:
    """Tight prior on the initial pose.

    Parameters
    ----------
    key : int
        Key of the pose.
    pose : (4, 4) array
        Prior mean, body-to-world (translation [m]).
    config : FusionConfig
        Gives ``initial_pose_std`` [m and rad, isotropic].

    Returns
    -------
    gtsam.PriorFactorPose3
    """
    return gtsam.PriorFactorPose3(key, gtsam.Pose3(pose), gtsam.noiseModel.Isotropic.Sigma(6, config.initial_pose_std))


class _PoseGraph:
    """Shared bookkeeping: the factors of each new step and dead-reckoning initial guesses."""

    name: ClassVar[str]
    needs_imu: ClassVar[bool] = False
    windowed: ClassVar[bool] = False
    """True when the constructor takes ``lag_s`` (a fixed-lag window of bounded memory)."""

    def __init__(self, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self._pose0 = as_pose("initial_pose", initial_pose)
        self._times: list[float] = []
        self._dts: list[float] = []
        self._bridged = [False]
        self._guess = gtsam.Pose3(self._pose0)

    def _new_factors(self, step: RadarStep) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        k = len(self._dts)
        if k == 0:
            self._times.append(step.t_start_s)
            graph.add(pose_prior(X(0), self._pose0, self.config))
            values.insert(X(0), gtsam.Pose3(self._pose0))
        graph.add(radar_between_factor(X(k), X(k + 1), step, self.config))
        if k >= 1:
            graph.add(constant_twist_factor((X(k - 1), X(k), X(k + 1)), (self._dts[-1], step.dt_s), self.config))
        self._guess = self._guess.compose(gtsam.Pose3.Expmap(to_gtsam_twist(step.twist) * step.dt_s))
        values.insert(X(k + 1), self._guess)
        self._dts.append(step.dt_s)
        self._times.append(step.t_end_s)
        self._bridged.append(not step.measured)
        return graph, values

    def _trajectory(self, values: gtsam.Values, marginals: Callable[[], Any] | None) -> Trajectory:
        """Poses from ``values``; covariances from ``marginals()`` (a key -> covariance function),
        left out when it is None or GTSAM finds the system too ill-conditioned for marginals."""
        n = len(self._times)
        poses = np.array([values.atPose3(X(k)).matrix() for k in range(n)])
        covs = None
        if marginals is not None:
            try:
                covariance = marginals()
                covs = np.array([to_gtsam_covariance(covariance(X(k))) for k in range(n)])
            except RuntimeError:
                covs = None
        return Trajectory(np.array(self._times), poses, covs, self.name, np.array(self._bridged))


_NO_PROGRESS_ERROR_PER_FACTOR = 10.0
"""With more whitened error than this per factor at the start, a Levenberg-Marquardt run that
accepts no step has failed (not converged): the start is far from any optimum."""


def optimize_or_raise(
    graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, params: gtsam.LevenbergMarquardtParams, name: str
) -> gtsam.Values:
    """Levenberg-Marquardt that refuses to hand back its start as a solution.

    Parameters
    ----------
    graph : gtsam.NonlinearFactorGraph
    initial : gtsam.Values
        The start (dead reckoning of the radar steps).
    params : gtsam.LevenbergMarquardtParams
    name : str
        Back-end name for the error message.

    Returns
    -------
    gtsam.Values
        The optimum.

    Raises
    ------
    EstimationError
        When LM accepts no step although the start's error is large (it then returns the start
        unchanged, which would pass dead reckoning off as the smoothed solution). Seen when one
        radar step claims a confident but wildly wrong rotation.
    """
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    result = optimizer.optimize()
    start = graph.error(initial)
    if optimizer.iterations() == 0 and start > _NO_PROGRESS_ERROR_PER_FACTOR * max(graph.size(), 1):
        raise EstimationError(
            f"{name}: Levenberg-Marquardt found no step that lowers the error from its start "
            f"({start:.3g} over {graph.size()} factors): the radar steps contradict the motion prior"
        )
    return result


@register_backend("gtsam-batch")
class GraphBatch(_PoseGraph):
    """Batch smoothing of the whole pose graph with Levenberg-Marquardt.

    Parameters
    ----------
    initial_pose : (4, 4) body pose at the first boundary; identity when None.
    config : FusionConfig.
    covariances : compute per-pose marginal covariances (GTSAM Marginals).

    Raises
    ------
    ConfigError
        If ``initial_pose`` is not a rigid transform.
    """

    modes: ClassVar[tuple[str, ...]] = ("smoothed",)

    def __init__(
        self, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None, covariances: bool = True
    ) -> None:
        super().__init__(initial_pose, config)
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self.covariances = covariances

    def add(self, step: RadarStep) -> PoseEstimate:
        """Append the step's factors; nothing is solved until :meth:`trajectory`.

        Parameters
        ----------
        step : RadarStep
            The next interval (body twist [m/s, rad/s] and covariance).

        Returns
        -------
        PoseEstimate
            The initial guess of the new pose (dead reckoning, no covariance): a batch
            smoother has no online estimate.
        """
        graph, values = self._new_factors(step)
        self.graph.push_back(graph)
        self.initial.insert(values)
        return PoseEstimate(step.t_end_s, self._guess.matrix(), None, not step.measured)

    def optimize(self) -> gtsam.Values:
        """The Levenberg-Marquardt solution from the dead-reckoning initial guess.

        Returns
        -------
        gtsam.Values
            Pose3 of every boundary, keyed by :func:`X`.
        """
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(_LM_MAX_ITERATIONS)
        params.setRelativeErrorTol(_LM_RELATIVE_TOL)
        params.setAbsoluteErrorTol(0.0)
        params.setLinearSolverType("MULTIFRONTAL_QR")  # Cholesky fails on weak-rotation graphs
        return optimize_or_raise(self.graph, self.initial, params, self.name)

    def trajectory(self) -> Trajectory:
        """The smoothed trajectory (and marginal covariances when asked).

        Returns
        -------
        Trajectory
            ``n_steps + 1`` poses; covariances (6, 6) in (v, omega) order
            ([m^2, rad^2]) when ``covariances`` is set, else None.
        """
        result = self.optimize()
        if not self.covariances:
            return self._trajectory(result, None)
        return self._trajectory(result, lambda: gtsam.Marginals(self.graph, result).marginalCovariance)


_ISAM2_CONVERGENCE_TOL = 1e-9
"""iSAM2 has converged when one more relinearising update moves no pose by more than this
(translation [m] and rotation [rad], the largest component of ``Log(X_old^-1 X_new)``)."""
_ISAM2_MAX_SWEEPS = 50
"""Relinearising updates at most when converging (:meth:`GraphIsam2.converge`)."""


@register_backend("gtsam-isam2")
class GraphIsam2(_PoseGraph):
    """Incremental smoothing with iSAM2: one ``update`` per radar step.

    :meth:`add` returns the online estimate of the newest pose (from the steps so far only);
    :meth:`trajectory` relinearises until converged and returns the smoothed estimate of
    every pose, which matches the batch solution (a test says so). With ``lag_s`` set the
    smoother keeps only the poses of the last ``lag_s`` seconds (GTSAM's
    ``IncrementalFixedLagSmoother``): constant memory and time per step over any drive;
    :meth:`trajectory` then returns every pose as last estimated (the older ones as they
    left the window).

    Parameters
    ----------
    initial_pose : (4, 4) array, optional
        Body pose at the first boundary; identity when None.
    config : FusionConfig, optional
        Priors, noise densities and robust loss.
    covariances : bool
        Compute per-pose marginal covariances (online: of the newest pose after each step).
    lag_s : float, optional
        Length of the fixed-lag window [s]; None keeps every pose (full iSAM2).

    Raises
    ------
    ConfigError
        If ``initial_pose`` is not a rigid transform or ``lag_s`` is not positive.
    """

    modes: ClassVar[tuple[str, ...]] = ("online", "smoothed")
    windowed: ClassVar[bool] = True

    def __init__(
        self,
        initial_pose: ArrayLike | None = None,
        config: FusionConfig | None = None,
        covariances: bool = True,
        lag_s: float | None = None,
    ) -> None:
        super().__init__(initial_pose, config)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(_ISAM2_RELINEARIZE_THRESHOLD)
        params.relinearizeSkip = 1
        # QR rather than Cholesky: radar steps with weak rotation (Doppler-only estimates,
        # sparse scenes) make the incremental normal equations too ill-conditioned for
        # Cholesky, which GTSAM reports as an indeterminate system.
        params.setFactorization("QR")
        if lag_s is not None and not (np.isfinite(lag_s) and lag_s > 0):
            from radar_odom.errors import ConfigError

            raise ConfigError(f"gtsam-isam2: expected lag_s None or > 0 [s], got {lag_s!r}")
        self.lag_s = lag_s
        self.isam = gtsam.ISAM2(params) if lag_s is None else gtsam.IncrementalFixedLagSmoother(float(lag_s), params)
        self.covariances = covariances
        self._final: dict[int, NDArray[np.float64]] = {}
        self.sweeps = 0
        """Relinearising updates the last :meth:`converge` needed."""

    def add(self, step: RadarStep) -> PoseEstimate:
        """Insert the step's factors, update the estimate and return the newest pose.

        Parameters
        ----------
        step : RadarStep
            The next interval (body twist [m/s, rad/s] and covariance).

        Returns
        -------
        PoseEstimate
            The online estimate of the pose at ``step.t_end_s`` (with its marginal covariance
            when ``covariances`` is set).
        """
        graph, values = self._new_factors(step)
        k = len(self._dts)
        if self.lag_s is None:
            self.isam.update(graph, values)
            self._guess = self.isam.calculateEstimatePose3(X(k))
            cov = to_gtsam_covariance(self.isam.marginalCovariance(X(k))) if self.covariances else None
        else:
            stamps = gtsam.FixedLagSmootherKeyTimestampMap()
            for key in values.keys():
                stamps.insert((key, self._times[-1] if key == X(k) else self._times[0]))
            self.isam.update(graph, values, stamps)
            estimate = self.isam.calculateEstimate()
            for key in estimate.keys():
                self._final[key] = estimate.atPose3(key).matrix()
            self._guess = estimate.atPose3(X(k))
            cov = to_gtsam_covariance(self.isam.marginalCovariance(X(k))) if self.covariances else None
        return PoseEstimate(step.t_end_s, self._guess.matrix(), cov, not step.measured)

    def latest_pose(self) -> NDArray[np.float64]:
        """(4, 4) current estimate of the newest pose (body to world, translation [m])."""
        return self._guess.matrix()

    def converge(self) -> None:
        """Relinearise (iSAM2 updates without new factors) until no pose moves by more than
        :data:`_ISAM2_CONVERGENCE_TOL`; the count is kept in :attr:`sweeps`.

        Raises
        ------
        EstimationError
            If it has not converged after :data:`_ISAM2_MAX_SWEEPS` updates.
        """
        n = len(self._times)
        before = self.isam.calculateEstimate()
        for sweep in range(1, _ISAM2_MAX_SWEEPS + 1):
            self.isam.update()
            after = self.isam.calculateEstimate()
            moved = max(
                float(np.max(np.abs(gtsam.Pose3.Logmap(before.atPose3(X(k)).between(after.atPose3(X(k)))))))
                for k in range(n)
                if after.exists(X(k))
            )
            before = after
            if moved <= _ISAM2_CONVERGENCE_TOL:
                self.sweeps = sweep
                return
        raise EstimationError(
            f"{self.name}: not converged after {_ISAM2_MAX_SWEEPS} relinearising updates "
            f"(the last moved a pose by {moved:.3g})"
        )

    def trajectory(self) -> Trajectory:
        """The smoothed estimate of every pose, after :meth:`converge` (full iSAM2).

        Returns
        -------
        Trajectory
            ``n_steps + 1`` poses; covariances (6, 6) in (v, omega) order when
            ``covariances`` is set and every pose is still in the smoother, else None.

        Raises
        ------
        EstimationError
            If iSAM2 does not converge.
        """
        if self.lag_s is not None:
            n = len(self._times)
            poses = np.array([self._final[X(k)] for k in range(n)])
            return Trajectory(np.array(self._times), poses, None, self.name, np.array(self._bridged))
        self.converge()
        marginals = (lambda: self.isam.marginalCovariance) if self.covariances else None
        return self._trajectory(self.isam.calculateEstimate(), marginals)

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
* Optional vehicle prior (``FusionConfig.nonholonomic_std_mps``): zero body lateral and
  vertical velocity, a CustomFactor on ``(X_k, X_{k+1})``.

A bridged step (invalid estimate) enters with its inflated covariance.

Factors are plain error functions bound with :func:`functools.partial` that fill their
Jacobians only when asked (gtsam ``python/gtsam/examples/CustomFactorExample.py``).
"""

from __future__ import annotations

from functools import partial
from typing import Any, ClassVar

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.fusion.base import FusionConfig, RadarStep, as_pose, register_backend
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
    "error_nonholonomic",
    "nonholonomic_factor",
    "GraphBatch",
    "GraphIsam2",
]

SWAP = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
"""(6, 6) permutation between our twist order (v, omega) and GTSAM's Pose3 tangent (omega, v); its own inverse."""
_POSE_VARIANCE_FLOOR = 1e-14
"""Variance added to every relative-pose covariance [m^2, rad^2]."""
_LM_MAX_ITERATIONS = 100
_LM_RELATIVE_TOL = 1e-12
_ISAM2_RELINEARIZE_THRESHOLD = 1e-3


def X(k: int) -> int:
    """Key of the pose at boundary ``k``."""
    return int(gtsam.symbol("x", k))


def to_gtsam_twist(twist: ArrayLike) -> NDArray[np.float64]:
    """(6,) GTSAM (omega, v) ordering of a (v, omega) twist (or back)."""
    return SWAP @ np.asarray(twist, dtype=np.float64)


def to_gtsam_covariance(cov: ArrayLike) -> NDArray[np.float64]:
    """(6, 6) covariance reordered between (v, omega) and (omega, v)."""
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


def error_nonholonomic(
    dt_s: float, this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None
) -> NDArray[np.float64]:
    """Vehicle prior on two consecutive poses: body lateral and vertical mean velocity (2,).

    ``e = [Log(X_0^-1 X_1)]_{v_y, v_z} / dt`` (GTSAM tangent indices 4 and 5).
    """
    x0, x1 = (values.atPose3(k) for k in this.keys())
    ha, hb, hl = (np.zeros((6, 6), order="F") for _ in range(3))
    log = gtsam.Pose3.Logmap(x0.between(x1, ha, hb), hl)
    if jacobians is not None:
        jacobians[0] = (hl @ ha)[4:] / dt_s
        jacobians[1] = (hl @ hb)[4:] / dt_s
    return log[4:] / dt_s


def nonholonomic_factor(k0: int, k1: int, dt_s: float, config: FusionConfig) -> gtsam.CustomFactor:
    """The vehicle prior of :func:`error_nonholonomic` with ``config.nonholonomic_std_mps``."""
    noise = gtsam.noiseModel.Isotropic.Sigma(2, float(config.nonholonomic_std_mps))
    return gtsam.CustomFactor(noise, [k0, k1], partial(error_nonholonomic, float(dt_s)))


def radar_between_factor(k0: int, k1: int, step: RadarStep, config: FusionConfig) -> gtsam.BetweenFactorPose3:
    """Radar ego-motion factor: relative pose ``Expmap([omega, v] dt)`` with ``dt^2``-scaled covariance."""
    measured = gtsam.Pose3.Expmap(to_gtsam_twist(step.twist) * step.dt_s)
    cov = to_gtsam_covariance(step.covariance) * step.dt_s**2 + _POSE_VARIANCE_FLOOR * np.eye(6)
    return gtsam.BetweenFactorPose3(k0, k1, measured, _noise(cov, config, robust=True))


def constant_twist_factor(keys: tuple[int, int, int], dt_s: tuple[float, float], config: FusionConfig) -> gtsam.CustomFactor:
    """The motion prior on three consecutive poses (see :func:`error_constant_twist`)."""
    sigmas = np.sqrt(SWAP @ config.twist_psd * (dt_s[0] + dt_s[1]) / 2)
    return gtsam.CustomFactor(
        gtsam.noiseModel.Diagonal.Sigmas(sigmas), list(keys), partial(error_constant_twist, (float(dt_s[0]), float(dt_s[1])))
    )


def body_velocity_factor(
    pose_key: int, vel_key: int, v_body_mps: ArrayLike, covariance: ArrayLike, config: FusionConfig
) -> gtsam.CustomFactor:
    """Body-velocity factor (see :func:`error_body_velocity`) with a (3, 3) covariance."""
    noise = _noise(np.asarray(covariance, dtype=np.float64), config, robust=True)
    return gtsam.CustomFactor(
        noise, [pose_key, vel_key], partial(error_body_velocity, np.asarray(v_body_mps, dtype=np.float64).copy())
    )


def pose_prior(key: int, pose: NDArray[np.float64], config: FusionConfig) -> gtsam.PriorFactorPose3:
    """Tight prior on the initial pose."""
    return gtsam.PriorFactorPose3(key, gtsam.Pose3(pose), gtsam.noiseModel.Isotropic.Sigma(6, config.initial_pose_std))


class _PoseGraph:
    """Shared bookkeeping: the factors of each new step and dead-reckoning initial guesses."""

    name: ClassVar[str]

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
        if self.config.nonholonomic_std_mps is not None:
            graph.add(nonholonomic_factor(X(k), X(k + 1), step.dt_s, self.config))
        if k >= 1:
            graph.add(constant_twist_factor((X(k - 1), X(k), X(k + 1)), (self._dts[-1], step.dt_s), self.config))
        self._guess = self._guess.compose(gtsam.Pose3.Expmap(to_gtsam_twist(step.twist) * step.dt_s))
        values.insert(X(k + 1), self._guess)
        self._dts.append(step.dt_s)
        self._times.append(step.t_end_s)
        self._bridged.append(not step.measured)
        return graph, values

    def _trajectory(self, values: gtsam.Values, covariance: Any) -> Trajectory:
        n = len(self._times)
        poses = np.array([values.atPose3(X(k)).matrix() for k in range(n)])
        covs = np.array([to_gtsam_covariance(covariance(X(k))) for k in range(n)]) if covariance else None
        return Trajectory(np.array(self._times), poses, covs, self.name, np.array(self._bridged))


@register_backend("gtsam-batch")
class GraphBatch(_PoseGraph):
    """Batch smoothing of the whole pose graph with Levenberg-Marquardt.

    Parameters
    ----------
    initial_pose : (4, 4) body pose at the first boundary; identity when None.
    config : FusionConfig.
    covariances : compute per-pose marginal covariances (GTSAM Marginals).
    """

    def __init__(
        self, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None, covariances: bool = True
    ) -> None:
        super().__init__(initial_pose, config)
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self.covariances = covariances

    def add(self, step: RadarStep) -> None:
        """Append the step's factors; nothing is solved until :meth:`trajectory`."""
        graph, values = self._new_factors(step)
        self.graph.push_back(graph)
        self.initial.insert(values)

    def optimize(self) -> gtsam.Values:
        """The Levenberg-Marquardt solution from the dead-reckoning initial guess."""
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(_LM_MAX_ITERATIONS)
        params.setRelativeErrorTol(_LM_RELATIVE_TOL)
        params.setAbsoluteErrorTol(0.0)
        return gtsam.LevenbergMarquardtOptimizer(self.graph, self.initial, params).optimize()

    def trajectory(self) -> Trajectory:
        """The smoothed trajectory (and marginal covariances when asked)."""
        result = self.optimize()
        cov = gtsam.Marginals(self.graph, result).marginalCovariance if self.covariances else None
        return self._trajectory(result, cov)


@register_backend("gtsam-isam2")
class GraphIsam2(_PoseGraph):
    """Incremental smoothing with iSAM2: one ``update`` per radar step.

    :meth:`latest_pose` is the online estimate after each update; :meth:`trajectory` the
    smoothed estimate of all poses so far, which matches the batch solution.
    """

    def __init__(
        self, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None, covariances: bool = True
    ) -> None:
        super().__init__(initial_pose, config)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(_ISAM2_RELINEARIZE_THRESHOLD)
        params.relinearizeSkip = 1
        self.isam = gtsam.ISAM2(params)
        self.covariances = covariances

    def add(self, step: RadarStep) -> None:
        """Insert the step's factors and update the estimate."""
        graph, values = self._new_factors(step)
        self.isam.update(graph, values)
        self._guess = self.isam.calculateEstimatePose3(X(len(self._dts)))

    def latest_pose(self) -> NDArray[np.float64]:
        """(4, 4) current estimate of the newest pose."""
        return self._guess.matrix()

    def trajectory(self) -> Trajectory:
        """The current smoothed estimate of every pose (after two extra relinearising updates)."""
        for _ in range(2):
            self.isam.update()
        cov = self.isam.marginalCovariance if self.covariances else None
        return self._trajectory(self.isam.calculateEstimate(), cov)

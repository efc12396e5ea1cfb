"""Accuracy metrics: the paper's APE and RTE (Eq. 32, 33) and standard pose APE/RPE through evo.

* :func:`ape` and :func:`velocity_ape`: the absolute error of an estimated quantity, the root
  mean square over frames of estimate minus truth (Eq. 32); the paper reports it for the
  velocity components [m/s].
* :func:`rte`: the relative trajectory error over ``N`` frames (Eq. 33), the RMS of the
  difference between the estimated and the true distance travelled from frame ``i`` to frame
  ``i + N``, over every ``i``.
* :func:`evo_ape` and :func:`evo_rpe`: the usual trajectory APE and RPE of SLAM evaluation,
  computed by the `evo <https://github.com/MichaelGrupp/evo>`_ library (SE(3) Umeyama
  alignment without scale when asked). Our inputs are copied into evo's objects, so evo's
  in-place alignment never touches them.

References
----------
.. [1] S. Yuan, S. Zhu, F. Fioranelli, A. G. Yarovoy, "3-D Ego-Motion Estimation Using
   Multi-Channel FMCW Radar", IEEE Trans. Radar Systems, 2023, Eq. 32-33; METHOD.md section 5.
.. [2] M. Grupp, "evo: Python package for the evaluation of odometry and SLAM", 2017.
.. [3] S. Umeyama, "Least-squares estimation of transformation parameters between two point
   patterns", IEEE TPAMI 13(4), 1991.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.egomotion.base import AXES, EgoMotion
from radar_odom.errors import DataFormatError
from radar_odom.fusion.trajectory import Trajectory

__all__ = ["ape", "VelocityApe", "velocity_ape", "rte", "PoseRelation", "evo_ape", "evo_rpe", "pose_nees"]

PoseRelation = Literal["translation", "rotation"]
"""What an evo metric compares: the translation part [m] or the rotation angle [rad]."""

_TIME_TOLERANCE_S = 1e-6
"""Largest difference between an estimate's pose time and the truth's at the same index [s]."""


def _as_2d(name: str, values: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DataFormatError(f"{name}: expected an (N,) or (N, d) array, got shape {arr.shape}")
    return arr


def ape(estimated: ArrayLike, truth: ArrayLike) -> NDArray[np.float64]:
    """Absolute error of an estimated quantity: the RMS of estimate minus truth (Eq. 32).

    Parameters
    ----------
    estimated : (N,) or (N, d) array
        Estimates per frame (any unit). Rows with a non-finite entry (invalid frames) are left
        out of every column.
    truth : array of the same shape
        True values at the same frames, all finite.

    Returns
    -------
    (d,) array
        ``sqrt(mean_i (x_est,i - x_true,i)^2)`` per column, in the unit of the inputs; NaN for
        every column when no row is finite.

    Raises
    ------
    DataFormatError
        When the shapes differ or the truth is not finite.
    """
    est, ref = _as_2d("ape: estimated", estimated), _as_2d("ape: truth", truth)
    if est.shape != ref.shape:
        raise DataFormatError(f"ape: expected truth of shape {est.shape}, got {ref.shape}")
    if not np.all(np.isfinite(ref)):
        raise DataFormatError("ape: the truth must be finite")
    rows = np.all(np.isfinite(est), axis=1)
    if not np.any(rows):
        return np.full(est.shape[1], np.nan)
    err = est[rows] - ref[rows]
    return np.sqrt(np.mean(err**2, axis=0))  # Eq. 32


@dataclass(frozen=True)
class VelocityApe:
    """APE (Eq. 32) of each twist component over a sequence of estimates."""

    rmse: dict[str, float]
    """Axis name (``vx`` ... ``wz``) -> RMS error over the valid frames [m/s or rad/s]."""
    n_valid: int
    """Frames with a valid estimate (those the RMS is over)."""
    n_frames: int
    """All frames."""

    def __getitem__(self, axis: str) -> float:
        """RMS error of one axis (``"vx"``, ..., ``"wz"``)."""
        return self.rmse[axis]


def velocity_ape(estimates: Sequence[EgoMotion], truth_twists: ArrayLike) -> VelocityApe:
    """APE (Eq. 32) of the six twist components of a sequence of estimates.

    Parameters
    ----------
    estimates : sequence of N EgoMotion
        Per-frame estimates in the radar frame; invalid ones (``valid = False`` or non-finite)
        are left out.
    truth_twists : (N, 6) array
        True twists (vx, vy, vz, wx, wy, wz) at the estimates' times, radar frame [m/s, rad/s].

    Returns
    -------
    VelocityApe
    """
    truth = np.asarray(truth_twists, dtype=np.float64)
    if truth.shape != (len(estimates), 6):
        raise DataFormatError(
            f"velocity_ape: expected truth of shape ({len(estimates)}, 6), got {truth.shape}"
        )
    est = np.array([e.twist if e.valid else np.full(6, np.nan) for e in estimates]).reshape(-1, 6)
    values = ape(est, truth) if len(estimates) else np.full(6, np.nan)
    n_valid = int(np.count_nonzero(np.all(np.isfinite(est), axis=1)))
    return VelocityApe({a: float(v) for a, v in zip(AXES, values)}, n_valid, len(estimates))


def rte(estimated_positions: ArrayLike, true_positions: ArrayLike, n_frames: int) -> float | None:
    """Relative trajectory error over ``n_frames`` frames (Eq. 33).

    Parameters
    ----------
    estimated_positions : (M, 3) array
        Estimated positions at consecutive frames [m].
    true_positions : (M, 3) array
        True positions at the same frames [m].
    n_frames : int
        Window length N >= 1 [frames].

    Returns
    -------
    float or None
        ``sqrt(mean_i (|p_est(i+N) - p_est(i)| - |p_gt(i+N) - p_gt(i)|)^2)`` over
        ``i = 0 .. M - N - 1`` [m]; None when ``M <= N`` (no window fits).
    """
    est = np.asarray(estimated_positions, dtype=np.float64)
    ref = np.asarray(true_positions, dtype=np.float64)
    if est.ndim != 2 or est.shape[1] != 3 or est.shape != ref.shape:
        raise DataFormatError(
            f"rte: expected two (M, 3) position arrays of equal shape, got {est.shape} and {ref.shape}"
        )
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise DataFormatError(f"rte: expected a window of at least 1 frame, got {n_frames!r}")
    if est.shape[0] <= n_frames:
        return None
    d_est = np.linalg.norm(est[n_frames:] - est[:-n_frames], axis=1)
    d_ref = np.linalg.norm(ref[n_frames:] - ref[:-n_frames], axis=1)
    return float(np.sqrt(np.mean((d_est - d_ref) ** 2)))  # Eq. 33


def _evo_pair(estimate: Trajectory, truth: Trajectory) -> tuple[Any, Any]:
    """Fresh evo trajectories (copies) of an estimate and its truth at the same times."""
    from evo.core.trajectory import PoseTrajectory3D

    if not isinstance(estimate, Trajectory) or not isinstance(truth, Trajectory):
        raise DataFormatError(
            f"evo metrics: expected two Trajectory objects, got {type(estimate).__name__} and "
            f"{type(truth).__name__}"
        )
    if len(estimate) != len(truth) or np.max(np.abs(estimate.times_s - truth.times_s)) > _TIME_TOLERANCE_S:
        raise DataFormatError(
            f"evo metrics: expected the truth at the estimate's {len(estimate)} pose times, got "
            f"{len(truth)} poses at other times"
        )
    if len(estimate) < 2:
        raise DataFormatError(f"evo metrics: expected at least 2 poses, got {len(estimate)}")

    def make(traj: Trajectory) -> Any:
        return PoseTrajectory3D(poses_se3=[p.copy() for p in traj.poses], timestamps=traj.times_s.copy())

    return make(estimate), make(truth)


def _relation(relation: PoseRelation) -> Any:
    from evo.core.metrics import PoseRelation as EvoRelation

    table = {"translation": EvoRelation.translation_part, "rotation": EvoRelation.rotation_angle_rad}
    if relation not in table:
        raise DataFormatError(f"evo metrics: relation must be 'translation' or 'rotation', got {relation!r}")
    return table[relation]


def _align(est: Any, ref: Any) -> None:
    """SE(3) Umeyama alignment of evo trajectory ``est`` onto ``ref`` (in place, on our copies)."""
    from evo.core.geometry import GeometryException

    try:
        est.align(ref, correct_scale=False)
    except GeometryException as exc:
        raise DataFormatError(
            "evo metrics: the SE(3) alignment is undefined for this trajectory (its positions are "
            f"collinear or coincide): {exc}"
        ) from exc


def evo_ape(
    estimate: Trajectory, truth: Trajectory, align: bool = True, relation: PoseRelation = "translation"
) -> float:
    """RMSE of the absolute pose error, by evo.

    Parameters
    ----------
    estimate, truth : Trajectory
        Poses at the same times (the truth sampled at the estimate's times).
    align : bool
        Align the estimate to the truth by the SE(3) transform of least squares (Umeyama,
        no scale) before comparing; False compares in the common world frame.
    relation : {"translation", "rotation"}
        Translation error [m] or rotation angle [rad].

    Returns
    -------
    float
        ``sqrt(mean_i e_i^2)`` of the per-pose errors [m or rad].

    Raises
    ------
    DataFormatError
        Trajectories at different times, or ``align`` on a truth whose positions are collinear
        (a straight drive: the rotation about its line is undefined).
    """
    from evo.core import metrics

    est, ref = _evo_pair(estimate, truth)
    if align:
        _align(est, ref)
    metric = metrics.APE(_relation(relation))
    metric.process_data((ref, est))
    return float(metric.get_statistic(metrics.StatisticsType.rmse))


def evo_rpe(
    estimate: Trajectory,
    truth: Trajectory,
    delta_frames: int = 1,
    align: bool = False,
    relation: PoseRelation = "translation",
) -> float:
    """RMSE of the relative pose error over ``delta_frames`` poses, by evo.

    Parameters
    ----------
    estimate, truth : Trajectory
        Poses at the same times.
    delta_frames : int
        Pose pairs ``(i, i + delta)`` compared [frames].
    align : bool
        SE(3)-align first (RPE barely depends on it; the option is there for completeness).
    relation : {"translation", "rotation"}
        Translation [m] or rotation angle [rad] of ``(T_ref,i^-1 T_ref,i+d)^-1 (T_est,i^-1 T_est,i+d)``.

    Returns
    -------
    float
        RMS of the relative errors; NaN when fewer than ``delta_frames + 1`` poses.
    """
    from evo.core import metrics

    if isinstance(delta_frames, bool) or not isinstance(delta_frames, (int, np.integer)) or delta_frames < 1:
        raise DataFormatError(f"evo_rpe: expected delta_frames >= 1, got {delta_frames!r}")
    est, ref = _evo_pair(estimate, truth)
    if len(estimate) <= delta_frames:
        return math.nan
    if align:
        _align(est, ref)
    metric = metrics.RPE(
        _relation(relation), delta=delta_frames, delta_unit=metrics.Unit.frames, all_pairs=False
    )
    metric.process_data((ref, est))
    return float(metric.get_statistic(metrics.StatisticsType.rmse))


def pose_nees(trajectory: Trajectory, truth_poses: ArrayLike) -> float:
    """Mean normalised estimation error squared of the poses against the truth (6 dof).

    Parameters
    ----------
    trajectory : Trajectory
        N poses with (N, 6, 6) covariances of their right perturbation ``T = T_est exp(delta)``,
        ``delta`` ordered (translation [m], rotation [rad]).
    truth_poses : (N, 4, 4) array
        True body-to-world poses at the same times.

    Returns
    -------
    float
        ``mean_k delta_k^T P_k^-1 delta_k`` with ``delta_k = Log(T_est^-1 T_true)``, over the
        poses whose covariance is finite and positive definite; a consistent estimator gives 6
        (a factor of 2 either way is the project's bar). NaN when no pose has a usable one.

    Raises
    ------
    DataFormatError
        If the trajectory has no covariances or the truth does not match its poses.
    """
    from radar_odom.motion import se3_log

    truth = np.asarray(truth_poses, dtype=np.float64)
    if trajectory.covariances is None:
        raise DataFormatError("pose_nees: expected a trajectory with per-pose covariances, got none")
    if truth.shape != trajectory.poses.shape:
        raise DataFormatError(f"pose_nees: expected truth of shape {trajectory.poses.shape}, got {truth.shape}")
    values = []
    for est, true, cov in zip(trajectory.poses, truth, trajectory.covariances):
        if not np.all(np.isfinite(cov)):
            continue
        d = np.sqrt(np.diag(cov))
        if np.any(d <= 0):
            continue
        delta = se3_log(np.linalg.inv(est) @ true)
        corr = cov / np.outer(d, d)  # Jacobi scaling: variances span many decades
        try:
            values.append(float((delta / d) @ np.linalg.solve(corr, delta / d)))
        except np.linalg.LinAlgError:
            continue
    return float(np.mean(values)) if values else math.nan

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
   Multi-Channel FMCW Radar", IEEE Trans. Radar Systems, 2023, Eq. 32-33; docs/method.md section 6.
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

__all__ = [
    "ape", "VelocityApe", "velocity_ape", "rte", "PoseRelation", "evo_ape", "evo_rpe", "evo_rpe_by_distance",
    "drift_percent", "KITTI_SEGMENTS_M", "pose_nees",
]

KITTI_SEGMENTS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
"""Segment lengths of the KITTI odometry benchmark's drift [m]."""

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


def _rpe_by_distance(estimate: Trajectory, truth: Trajectory, distance_m: float) -> NDArray[np.float64] | None:
    """Translation errors [m] of every pose pair whose reference path between them is
    ``distance_m`` long (evo's ``all_pairs`` by path, 1 % tolerance), or None when the
    reference is shorter."""
    from evo.core import metrics
    from evo.core.filters import FilterException

    if not (isinstance(distance_m, (int, float)) and math.isfinite(distance_m) and distance_m > 0):
        raise DataFormatError(f"RPE by distance: expected a positive distance [m], got {distance_m!r}")
    est, ref = _evo_pair(estimate, truth)
    metric = metrics.RPE(
        metrics.PoseRelation.translation_part, delta=float(distance_m), delta_unit=metrics.Unit.meters,
        rel_delta_tol=0.01, all_pairs=True, pairs_from_reference=True,
    )
    try:
        metric.process_data((ref, est))
    except (FilterException, metrics.MetricsException):
        return None
    return np.asarray(metric.error, dtype=np.float64)


def evo_rpe_by_distance(estimate: Trajectory, truth: Trajectory, distance_m: float) -> float:
    """RMSE of the relative translation error over pose pairs ``distance_m`` apart along the
    reference path [m], by evo (every pair, KITTI-style); NaN when the reference is shorter.

    Raises
    ------
    DataFormatError
        Trajectories at different times, or a distance that is not positive.
    """
    err = _rpe_by_distance(estimate, truth, distance_m)
    return math.nan if err is None or err.size == 0 else float(np.sqrt(np.mean(err**2)))


def drift_percent(
    estimate: Trajectory, truth: Trajectory, segments_m: Sequence[float] = KITTI_SEGMENTS_M
) -> tuple[float, dict[float, float]]:
    """KITTI-style drift: mean translation error over segments of each length, in % of the length.

    For every length ``L`` of ``segments_m`` and every pose pair whose reference path between
    them is ``L`` long, the translation part of the relative pose error (evo's RPE by path,
    every pair) divided by ``L``; the mean over pairs per length, and the mean over the lengths
    that the reference is long enough for.

    Returns
    -------
    mean : float
        Mean drift over the lengths measured [%]; NaN when none fits.
    per_length : dict
        Length [m] to its mean drift [%] (lengths longer than the reference are left out).
    """
    per_length: dict[float, float] = {}
    for length in segments_m:
        err = _rpe_by_distance(estimate, truth, float(length))
        if err is not None and err.size:
            per_length[float(length)] = float(100.0 * np.mean(err) / float(length))
    mean = float(np.mean(list(per_length.values()))) if per_length else math.nan
    return mean, per_length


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


# -- consistency of the claimed covariances (velocity and rotation NEES) ------------------

CHI2_3DOF_99 = 11.345
"""99 % point of chi-square with 3 degrees of freedom: a consistent 3-dof NEES exceeds it in 1 %
of frames."""


def claims_rotation(estimate: EgoMotion) -> bool:
    """Whether an estimate claims its rotation: ``diagnostics["rotation_claimed"]`` when the
    estimator says so, else every rotation variance finite and below 1 (rad/s)^2."""
    if not estimate.valid:
        return False
    flag = estimate.diagnostics.get("rotation_claimed")
    if flag is not None:
        return bool(flag)
    var = np.diag(estimate.covariance)[3:]
    return bool(np.all(np.isfinite(var)) and np.all(var < 1.0))


def block_nees(estimate: EgoMotion, truth: NDArray[np.float64], block: slice) -> float:
    """``e^T C^-1 e`` of one 3-dof block (NaN when its covariance is unusable)."""
    e = estimate.twist[block] - truth[block]
    cov = estimate.covariance[block, block]
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(cov))):
        return math.nan
    d = np.sqrt(np.diag(cov))
    if np.any(d <= 0):
        return math.nan
    try:
        return float((e / d) @ np.linalg.solve(cov / np.outer(d, d), e / d))  # Jacobi scaling
    except np.linalg.LinAlgError:
        return math.nan


def _truth_rows(name: str, estimates: Sequence[EgoMotion], truth_twists: ArrayLike) -> NDArray[np.float64]:
    truth = np.asarray(truth_twists, dtype=np.float64)
    if truth.shape != (len(estimates), 6):
        raise DataFormatError(f"{name}: expected truth of shape ({len(estimates)}, 6), got {truth.shape}")
    return truth


def velocity_nees_values(estimates: Sequence[EgoMotion], truth_twists: ArrayLike) -> NDArray[np.float64]:
    """Per-frame 3-dof velocity NEES ``e_v^T C_vv^-1 e_v`` (NaN for invalid frames), (N,).

    Parameters
    ----------
    estimates : sequence of N EgoMotion
        Per-frame estimates.
    truth_twists : (N, 6) array
        True twists (vx, vy, vz, wx, wy, wz) [m/s, rad/s].

    Returns
    -------
    (N,) array
        The squared Mahalanobis velocity error of each frame; chi-square(3) (mean 3) for a
        consistent estimator.

    Raises
    ------
    DataFormatError
        If the truth does not have shape (N, 6).
    """
    truth = _truth_rows("velocity_nees_values", estimates, truth_twists)
    return np.array(
        [block_nees(e, t, slice(0, 3)) if e.valid else math.nan for e, t in zip(estimates, truth)], dtype=np.float64
    )


def velocity_nees(estimates: Sequence[EgoMotion], truth_twists: ArrayLike) -> float:
    """Mean 3-dof velocity NEES over the valid frames (3 for a consistent estimator).

    Parameters
    ----------
    estimates : sequence of N EgoMotion
        Per-frame estimates; invalid ones are left out.
    truth_twists : (N, 6) array
        True twists [m/s, rad/s].

    Returns
    -------
    float
        ``mean_k e_k^T C_k^-1 e_k`` over the velocity block; NaN when no frame is valid.
    """
    values = velocity_nees_values(estimates, truth_twists)
    values = values[np.isfinite(values)]
    return float(np.mean(values)) if values.size else math.nan


def rotation_nees(estimates: Sequence[EgoMotion], truth_twists: ArrayLike) -> float | None:
    """Mean 3-dof rotation NEES over the frames that claim their rotation.

    Parameters
    ----------
    estimates : sequence of N EgoMotion
        Per-frame estimates; a frame claims its rotation when ``diagnostics["rotation_claimed"]``
        says so or, without that key, when its rotation variances are all below 1 (rad/s)^2.
    truth_twists : (N, 6) array
        True twists [m/s, rad/s].

    Returns
    -------
    float or None
        ``mean_k e_w^T C_ww^-1 e_w`` over the claiming frames (3 when consistent); None when no
        frame claims its rotation.
    """
    truth = _truth_rows("rotation_nees", estimates, truth_twists)
    values = [block_nees(e, t, slice(3, 6)) for e, t in zip(estimates, truth) if claims_rotation(e)]
    values = [v for v in values if math.isfinite(v)]
    return float(np.mean(values)) if values else None


def rotation_claim_fraction(estimates: Sequence[EgoMotion]) -> float:
    """Share of the valid frames that claim their rotation (see :func:`rotation_nees`), in [0, 1].

    Parameters
    ----------
    estimates : sequence of EgoMotion

    Returns
    -------
    float
        Claiming frames over valid frames; NaN when no frame is valid.
    """
    valid = [e for e in estimates if e.valid]
    return float(np.mean([claims_rotation(e) for e in valid])) if valid else math.nan


def claimed_rotation_rmse(estimates: Sequence[EgoMotion], truth_twists: ArrayLike) -> NDArray[np.float64] | None:
    """RMS error (wx, wy, wz) [rad/s] over the frames that claim their rotation; None if none do.

    Parameters
    ----------
    estimates : sequence of N EgoMotion
    truth_twists : (N, 6) array
        True twists [m/s, rad/s].

    Returns
    -------
    (3,) array or None
    """
    truth = _truth_rows("claimed_rotation_rmse", estimates, truth_twists)
    err = [e.angular_velocity_radps - t[3:] for e, t in zip(estimates, truth) if claims_rotation(e)]
    return np.sqrt(np.mean(np.square(err), axis=0)) if err else None


def fraction_above(values: ArrayLike, threshold: float = CHI2_3DOF_99) -> float:
    """Share of the finite ``values`` above ``threshold`` (default chi-square(3)'s 99 % point).

    Parameters
    ----------
    values : (N,) array
        E.g. :func:`velocity_nees_values`; NaN entries are left out.
    threshold : float
        Bound.

    Returns
    -------
    float
        In [0, 1]; NaN when no value is finite.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    return float(np.mean(v > threshold)) if v.size else math.nan


__all__ += [
    "CHI2_3DOF_99",
    "velocity_nees_values",
    "velocity_nees",
    "rotation_nees",
    "rotation_claim_fraction",
    "claimed_rotation_rmse",
    "fraction_above",
]

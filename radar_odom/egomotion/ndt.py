"""NDT baseline: scan-to-scan registration of radar point clouds (Rapp et al. family).

Each scan's points are clustered with DBSCAN (eps 2 m, min_samples 5, scikit-learn's); points
labelled noise are dropped. The reference (earlier) scan's clustered points become normal
distributions, one per occupied grid cell (Biber and Strasser's NDT) or one per cluster; the
later scan is registered to them by maximising Magnusson's NDT score
``sum_i sum_k -d1 exp(-d2 / 2 q^T C_k^-1 q)``, ``q = R x_i + t - mu_k``, with
:func:`scipy.optimize.minimize` (BFGS, analytic gradient). The registered pose of the later
scan in the earlier one's frame is ``exp(xi dt)`` for a constant body twist xi, so the
velocity is ``se3_log(pose) / dt``. As Rapp et al., the registration is planar by default
(x-y, giving vx, vy and the yaw rate); ``dimensions=3`` registers in 3-D.

**Decision (library)**: no maintained Python NDT fits. PCL's NDT has only unmaintained Python
bindings (python-pcl 2019, pclpy 2018); Open3D's recent ``registration_ndt`` is 3-D only (the
radar method is planar), a Gauss-Newton Mahalanobis variant rather than the NDT score, and a
large binary dependency; probreg has no NDT. This module is a compact NDT on scipy.optimize.

**Decision (single frame)**: with no previous frame (the first one, and every trial of the
single-frame Monte Carlo harness), :class:`NdtEstimator` registers the point clouds of the
frame's first and last chirp groups (``group_length`` chirps each, ``n_chirps - group_length``
chirps apart: 3.84 ms for Table I, so about 5 cm of travel against a 0.15 m range bin). Its
velocities are then poor, as the paper's NDT numbers are; ``single_frame="invalid"`` makes
such a frame invalid instead.

Not observed: vz, pitch and roll rates for the planar registration, reported as 0 with
variance :data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE`.

References
----------
.. [1] P. Biber, W. Strasser, "The normal distributions transform: a new approach to laser
   scan matching", IROS 2003.
.. [2] M. Magnusson, "The Three-Dimensional Normal-Distributions Transform", PhD thesis,
   Orebro University, 2009 (score constants d1, d2, Eq. 6.8).
.. [3] M. Rapp, M. Barjenbruch, K. Dietmayer, M. Hahn, J. Dickmann, "Clustering improved grid
   map registration using the normal distributions transform", IEEE IV 2015; M. Rapp et al.,
   "Probabilistic ego-motion estimation using multiple automotive radar sensors", RAS 2017.
.. [4] Yuan et al. 2023, Section IV; docs/method.md sections 5.4 and 9.6.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from radar_odom.egomotion.base import EgoMotion, build_config, partial_ego_motion, register_estimator
from radar_odom.egomotion.cells import CellExtractionError
from radar_odom.egomotion.pointcloud import PointCloud, PointCloudConfig, point_cloud_from_frame
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.frame import Frame
from radar_odom.motion import euler_to_rotation, rotation_to_euler, se3_exp, se3_log

__all__ = [
    "NdtConfig",
    "NdtRegistration",
    "NdtEstimator",
    "clustered_points",
    "ndt_components",
    "ndt_register",
]

_ASSOCIATION_SIGMAS = 5.0
"""A point is scored against the distributions within this many standard deviations (Mahalanobis)."""
_MATCH_PROBABILITY = 0.99
"""A point is matched (for the covariance) when its Mahalanobis distance to its best
distribution is within the chi-square quantile of this probability."""
_CHUNK = 1024
"""Points per block when all point-distribution distances are formed."""


@dataclass(frozen=True)
class NdtConfig:
    """Settings of :func:`ndt_register` and :class:`NdtEstimator`.

    Raises
    ------
    ConfigError
        If ``point_cloud`` has the wrong type, a choice field an unknown value, a length is
        not positive and finite, a ratio is outside (0, 1), or a count is below its minimum.
    """

    point_cloud: PointCloudConfig = field(default_factory=PointCloudConfig)
    """How a raw frame becomes a point cloud (default all chirps of the frame)."""
    dimensions: Literal[2, 3] = 2
    """2: planar registration in x-y (Rapp et al.), giving vx, vy, yaw rate; 3: full 3-D."""
    components: Literal["grid", "clusters"] = "grid"
    """``grid``: one normal distribution per occupied cell of a regular grid (Biber and
    Strasser); ``clusters``: one per DBSCAN cluster."""
    cell_size_m: float = 2.0
    """Edge of the grid cells [m]; also the scale of the score's outlier term."""
    min_points_per_cell: int = 3
    """Cells (or clusters) with fewer points get no distribution (at least dimensions + 1 are used)."""
    cluster_eps_m: float = 2.0
    """DBSCAN neighbourhood radius [m] (the paper: 2 m)."""
    cluster_min_samples: int = 5
    """DBSCAN core-point count (the paper: 5)."""
    outlier_ratio: float = 0.55
    """Share of outliers assumed by Magnusson's score (sets d1, d2)."""
    min_eigenvalue_ratio: float = 1e-3
    """Covariance eigenvalues are raised to at least this share of the largest (Magnusson)."""
    min_std_m: float = 0.05
    """and to at least this standard deviation [m], so that collinear cells stay invertible."""
    max_iterations: int = 100
    """BFGS iterations per association pass."""
    association_passes: int = 5
    """Re-associations of points with distributions at most (stops when they no longer change)."""
    min_points: int = 6
    """Fewer clustered points in either scan, or fewer matched points, make the result invalid."""
    max_translation_m: float | None = None
    """A solution farther than this from the initial guess is rejected as diverged [m]; None:
    one cell (``cell_size_m``), about the basin of the NDT score."""
    group_length: int = 64
    """Chirps per group for the single-frame registration (first and last group of the frame)."""
    single_frame: Literal["chirp-groups", "invalid"] = "chirp-groups"
    """Without a previous frame: register the frame's first and last chirp groups, or return invalid."""

    def __post_init__(self) -> None:
        if not isinstance(self.point_cloud, PointCloudConfig):
            raise ConfigError(
                f"NdtConfig.point_cloud must be a PointCloudConfig, got {type(self.point_cloud).__name__}"
            )
        for name, choices in (
            ("dimensions", (2, 3)),
            ("components", ("grid", "clusters")),
            ("single_frame", ("chirp-groups", "invalid")),
        ):
            if getattr(self, name) not in choices or isinstance(getattr(self, name), bool):
                raise ConfigError(f"NdtConfig.{name} must be one of {choices}, got {getattr(self, name)!r}")
        for name in ("cell_size_m", "cluster_eps_m", "min_std_m", "max_translation_m"):
            value = getattr(self, name)
            if value is None and name == "max_translation_m":
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ConfigError(f"NdtConfig.{name} must be a positive finite number, got {value!r}")
        for name, lo, hi in (("outlier_ratio", 0.0, 1.0), ("min_eigenvalue_ratio", 0.0, 1.0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo < value < hi:
                raise ConfigError(f"NdtConfig.{name} must be in ({lo}, {hi}), got {value!r}")
        for name, minimum in (
            ("min_points_per_cell", 1),
            ("cluster_min_samples", 1),
            ("max_iterations", 1),
            ("association_passes", 1),
            ("min_points", 1),
            ("group_length", 2),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ConfigError(f"NdtConfig.{name} must be an integer >= {minimum}, got {value!r}")


@dataclass(frozen=True, eq=False)
class NdtRegistration:
    """Result of :func:`ndt_register`: the moving scan's pose in the reference scan's frame."""

    pose: NDArray[np.float64]
    """(4, 4) rigid transform taking moving-scan coordinates into the reference frame (planar
    registrations have z, pitch and roll zero)."""
    parameters: NDArray[np.float64]
    """(p,) (tx, ty, yaw) in 2-D or (tx, ty, tz, pitch, roll, yaw) in 3-D [m, rad], with
    ``R = Rz(yaw) Ry(roll) Rx(pitch)`` (Eq. 8)."""
    covariance: NDArray[np.float64]
    """(p, p) covariance of the parameters: ``sigma^2 (sum_i J_i^T C_i^-1 J_i)^-1`` over the
    matched points, sigma^2 their mean squared Mahalanobis distance per degree of freedom. It
    treats the points as samples of the cell distributions, so it is conservative."""
    n_reference: int
    """Reference points kept by the clustering."""
    n_moving: int
    """Moving points kept by the clustering."""
    n_components: int
    """Normal distributions built from the reference."""
    n_matched: int
    """Moving points within the 99 % Mahalanobis gate of a distribution at the solution."""
    score: float
    """NDT score at the solution (larger is better)."""
    converged: bool
    """Whether the last optimisation ended at a stationary point by the project's own test
    (the decrease a Newton step would still bring is negligible; not the optimiser's flag)."""
    iterations: int
    """Optimiser iterations over all association passes."""

    def __post_init__(self) -> None:
        for name in ("pose", "parameters", "covariance"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


def _as_points(name: str, points: ArrayLike) -> NDArray[np.float64]:
    arr = np.array(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise DataFormatError(f"{name} must have shape (n, 2) or (n, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataFormatError(
            f"{name} must be finite, got {int(np.count_nonzero(~np.isfinite(arr)))} bad values"
        )
    return arr


def clustered_points(points: ArrayLike, eps_m: float = 2.0, min_samples: int = 5) -> NDArray[np.intp]:
    """DBSCAN cluster label of every point (scikit-learn), -1 for noise.

    Parameters
    ----------
    points : (n, d) array
        Positions [m].
    eps_m : float
        Neighbourhood radius [m].
    min_samples : int
        Points (itself included) within ``eps_m`` that make a core point.

    Returns
    -------
    (n,) int array
        Labels 0, 1, ... per cluster, -1 for points in no cluster.
    """
    from sklearn.cluster import DBSCAN

    pts = _as_points("points", points)
    if pts.shape[0] == 0:
        return np.zeros(0, dtype=np.intp)
    return DBSCAN(eps=float(eps_m), min_samples=int(min_samples)).fit(pts).labels_.astype(np.intp)


def ndt_components(
    points: ArrayLike, labels: ArrayLike | None, config: NdtConfig | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Normal distributions of a reference scan: means (K, d) and covariances (K, d, d) [m, m^2].

    Points with label -1 are left out. ``config.components`` chooses one distribution per
    occupied grid cell of ``cell_size_m`` or one per cluster label; a cell or cluster needs at
    least ``max(min_points_per_cell, d + 1)`` points. Covariances (unbiased) are regularised:
    eigenvalues below ``min_eigenvalue_ratio`` times the largest, or below ``min_std_m^2``,
    are raised to that floor.

    Parameters
    ----------
    points : (n, d) array
        Reference scan positions [m], d = 2 or 3.
    labels : (n,) int array or None
        DBSCAN labels from :func:`clustered_points` (-1: noise, left out); None: all points
        used, as one cluster.
    config : NdtConfig, optional
        ``components``, ``cell_size_m``, ``min_points_per_cell``, ``min_eigenvalue_ratio``
        and ``min_std_m`` are used; default :class:`NdtConfig()`.

    Returns
    -------
    means : (K, d) array
        Mean of each distribution [m].
    covariances : (K, d, d) array
        Regularised covariance of each distribution [m^2]. K may be 0.

    Raises
    ------
    DataFormatError
        If ``points`` is not a finite (n, 2) or (n, 3) array or ``labels`` is not (n,).
    """
    cfg = config or NdtConfig()
    pts = _as_points("points", points)
    d = pts.shape[1]
    lab = np.zeros(pts.shape[0], dtype=np.intp) if labels is None else np.asarray(labels, dtype=np.intp)
    if lab.shape != (pts.shape[0],):
        raise DataFormatError(f"labels must have shape ({pts.shape[0]},), got {lab.shape}")
    keep = lab >= 0
    pts, lab = pts[keep], lab[keep]
    if cfg.components == "grid":
        keys = np.floor(pts / cfg.cell_size_m).astype(np.int64)
        _, group = np.unique(keys, axis=0, return_inverse=True)
    else:
        _, group = np.unique(lab, return_inverse=True)
    group = group.reshape(-1)
    n_groups = int(group.max()) + 1 if group.size else 0
    counts = np.bincount(group, minlength=n_groups)
    usable = np.flatnonzero(counts >= max(cfg.min_points_per_cell, d + 1))
    if usable.size == 0:
        return np.zeros((0, d)), np.zeros((0, d, d))
    sums = np.zeros((n_groups, d))
    np.add.at(sums, group, pts)
    means = sums / np.maximum(counts, 1)[:, None]
    dev = pts - means[group]
    scatter = np.zeros((n_groups, d, d))
    np.add.at(scatter, group, dev[:, :, None] * dev[:, None, :])
    cov = scatter[usable] / (counts[usable] - 1)[:, None, None]
    vals, vecs = np.linalg.eigh(cov)
    floor = np.maximum(cfg.min_eigenvalue_ratio * vals[:, -1:], cfg.min_std_m**2)
    vals = np.maximum(vals, floor)
    cov = np.einsum("kij,kj,klj->kil", vecs, vals, vecs)
    return means[usable], cov


def _score_constants(outlier_ratio: float, cell_size_m: float, d: int) -> tuple[float, float]:
    """Magnusson's (2009, Eq. 6.8) d1 < 0 and d2 > 0 of the score ``-d1 exp(-d2 s / 2)``."""
    c1 = 10.0 * (1.0 - outlier_ratio)
    c2 = outlier_ratio / cell_size_m**d
    d3 = -math.log(c2)
    d1 = -math.log(c1 + c2) - d3
    d2 = -2.0 * math.log((-math.log(c1 * math.exp(-0.5) + c2) - d3) / d1)
    return d1, d2


def _rotation(angles: NDArray[np.float64], d: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rotation (d, d) and its derivatives (n_angles, d, d) w.r.t. yaw (2-D) or (pitch, roll, yaw) (3-D)."""
    if d == 2:
        c, s = math.cos(angles[0]), math.sin(angles[0])
        return np.array([[c, -s], [s, c]]), np.array([[[-s, -c], [c, -s]]])
    cx, sx = math.cos(angles[0]), math.sin(angles[0])
    cy, sy = math.cos(angles[1]), math.sin(angles[1])
    cz, sz = math.cos(angles[2]), math.sin(angles[2])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    drx = np.array([[0, 0, 0], [0, -sx, -cx], [0, cx, -sx]])
    dry = np.array([[-sy, 0, cy], [0, 0, 0], [-cy, 0, -sy]])
    drz = np.array([[-sz, -cz, 0], [cz, -sz, 0], [0, 0, 0]])
    return rz @ ry @ rx, np.stack([rz @ ry @ drx, rz @ dry @ rx, drz @ ry @ rx])  # Eq. 8


def _pose_matrix(params: NDArray[np.float64], d: int) -> NDArray[np.float64]:
    """4 x 4 pose of the parameters (planar ones embedded with z = 0)."""
    pose = np.eye(4)
    if d == 2:
        pose[:2, :2] = _rotation(params[2:], 2)[0]
        pose[:2, 3] = params[:2]
    else:
        pose[:3, :3] = euler_to_rotation(*params[3:])
        pose[:3, 3] = params[:3]
    return pose


def _pose_parameters(pose: NDArray[np.float64], d: int) -> NDArray[np.float64]:
    """Inverse of :func:`_pose_matrix` (planar: the yaw and x-y translation of the pose)."""
    euler = rotation_to_euler(pose[:3, :3])
    if d == 2:
        return np.array([pose[0, 3], pose[1, 3], euler[2]])
    return np.concatenate([pose[:3, 3], euler])


def _mahalanobis(
    x: NDArray[np.float64], means: NDArray[np.float64], inv_cov: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(n, K) squared Mahalanobis distances of n points to K distributions, in blocks of points."""
    out = np.empty((x.shape[0], means.shape[0]))
    for i0 in range(0, x.shape[0], _CHUNK):
        q = x[i0 : i0 + _CHUNK, None, :] - means[None]  # (b, K, d)
        out[i0 : i0 + _CHUNK] = np.einsum("bki,kij,bkj->bk", q, inv_cov, q)
    return out



_STATIONARY_RELATIVE_DECREASE = 1e-9
"""A registration has converged when the decrease still predicted by a Newton step is at most
this share of the score's magnitude (see :func:`_stationary`)."""


def _stationary(score: float, gradient: NDArray[np.float64], inverse_hessian: NDArray[np.float64]) -> bool:
    """The project's own convergence test of a minimisation, independent of the optimiser's flag.

    A quasi-Newton run ends with ``success = False`` when its line search can no longer make
    progress in floating point ("precision loss"), which happens at an optimum as much as away
    from it, and depends on the optimiser's release. Instead: the decrease a Newton step
    would still bring, ``g^T H^-1 g / 2`` with the optimiser's inverse-Hessian estimate, is
    negligible against the score.
    """
    g = np.asarray(gradient, dtype=np.float64)
    h_inv = np.asarray(inverse_hessian, dtype=np.float64)
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(h_inv)) and math.isfinite(score)):
        return False
    predicted = 0.5 * abs(float(g @ h_inv @ g))
    return predicted <= _STATIONARY_RELATIVE_DECREASE * max(abs(score), 1e-12)

def ndt_register(
    reference: ArrayLike,
    moving: ArrayLike,
    config: NdtConfig | None = None,
    initial_pose: ArrayLike | None = None,
) -> NdtRegistration:
    """Register a moving scan to a reference scan with the normal distributions transform.

    Parameters
    ----------
    reference : (n, d) array
        Reference (earlier) scan positions [m], d = 2 (x, y) or 3.
    moving : (m, d) array
        Moving (later) scan positions [m], same d.
    config : NdtConfig, optional
        Clustering, distributions and score settings (``dimensions`` is taken from the arrays).
    initial_pose : (4, 4) array, optional
        Starting guess of the moving scan's pose in the reference frame; identity by default.

    Returns
    -------
    NdtRegistration
        Pose (4, 4), parameters [m, rad] and their covariance, point counts and score.

    Raises
    ------
    EstimationError
        Too few clustered points, no distributions, too few matched points, a solution more
        than ``max_translation_m`` from the initial guess, or a singular information matrix.
    DataFormatError
        ``reference`` or ``moving`` is not a finite (n, 2) or (n, 3) array, or their
        dimensions differ.

    Notes
    -----
    Cost (minimised): ``f(p) = sum_(i,k) d1 exp(-d2 s_ik / 2)`` with
    ``s_ik = q^T C_k^-1 q``, ``q = R(p) x_i + t(p) - mu_k`` over the pairs within
    :data:`_ASSOCIATION_SIGMAS` of each other at the start of a pass; gradient
    ``sum d1 (-d2 / 2) exp(-d2 s / 2) 2 (C_k^-1 q)^T J_i``, ``J_i = [I, dR/da x_i]``.
    """
    from scipy.optimize import minimize

    cfg = config or NdtConfig()
    ref = _as_points("reference", reference)
    mov = _as_points("moving", moving)
    d = ref.shape[1]
    if mov.shape[1] != d:
        raise DataFormatError(
            f"reference and moving must have the same dimension, got {d} and {mov.shape[1]}"
        )
    n_par = 3 if d == 2 else 6
    # Clusters select the points (noise dropped) in both scans.
    ref_labels = clustered_points(ref, cfg.cluster_eps_m, cfg.cluster_min_samples)
    mov_keep = clustered_points(mov, cfg.cluster_eps_m, cfg.cluster_min_samples) >= 0
    n_ref, n_mov = int(np.count_nonzero(ref_labels >= 0)), int(np.count_nonzero(mov_keep))
    if min(n_ref, n_mov) < cfg.min_points:
        raise EstimationError(
            f"NDT: {n_ref} reference and {n_mov} moving points in DBSCAN clusters, "
            f"need {cfg.min_points} in each"
        )
    x = mov[mov_keep]
    means, cov = ndt_components(ref, ref_labels, cfg)
    if means.shape[0] == 0:
        raise EstimationError("NDT: no cell of the reference scan holds enough clustered points")
    inv_cov = np.linalg.inv(cov)
    d1, d2 = _score_constants(cfg.outlier_ratio, cfg.cell_size_m, d)

    def transform(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Transformed points (n, d) and their Jacobians (n, d, n_par)."""
        rot, drot = _rotation(p[d:], d)
        moved = x @ rot.T + p[:d]
        jac = np.empty((x.shape[0], d, n_par))
        jac[:, :, :d] = np.eye(d)
        jac[:, :, d:] = np.einsum("aij,nj->nia", drot, x)
        return moved, jac

    def cost(
        p: NDArray[np.float64], pi: NDArray[np.intp], pk: NDArray[np.intp]
    ) -> tuple[float, NDArray[np.float64]]:
        moved, jac = transform(p)
        q = moved[pi] - means[pk]  # (pairs, d)
        cq = np.einsum("nij,nj->ni", inv_cov[pk], q)
        e = np.exp(-0.5 * d2 * np.sum(q * cq, axis=1))
        grad = np.einsum("n,ni,nia->a", -d1 * d2 * e, cq, jac[pi])
        return float(d1 * np.sum(e)), grad

    p = (
        np.zeros(n_par)
        if initial_pose is None
        else _pose_parameters(np.asarray(initial_pose, dtype=np.float64), d)
    )
    p0 = p.copy()
    pairs: tuple[NDArray[np.intp], NDArray[np.intp]] | None = None
    iterations, converged = 0, False
    for _ in range(cfg.association_passes):
        s = _mahalanobis(transform(p)[0], means, inv_cov)
        new = np.nonzero(s < _ASSOCIATION_SIGMAS**2)
        if pairs is not None and all(np.array_equal(a, b) for a, b in zip(pairs, new)):
            break
        pairs = new
        if pairs[0].size == 0:
            raise EstimationError("NDT: no moving point lies near a distribution of the reference scan")
        res = minimize(cost, p, args=pairs, jac=True, method="BFGS", options={"maxiter": cfg.max_iterations})
        p, iterations = res.x, iterations + int(res.nit)
        converged = _stationary(res.fun, res.jac, res.hess_inv)

    step = float(np.linalg.norm(p[:d] - p0[:d]))
    limit = cfg.cell_size_m if cfg.max_translation_m is None else cfg.max_translation_m
    if not (np.all(np.isfinite(p)) and step <= limit):
        raise EstimationError(
            f"NDT diverged: the solution is {step:.3g} m from the initial guess, more than {limit:.3g} m"
        )

    # Covariance from the matched points, each with its best distribution (Gauss-Newton).
    moved, jac = transform(p)
    s = _mahalanobis(moved, means, inv_cov)
    best = np.argmin(s, axis=1)
    s_best = s[np.arange(s.shape[0]), best]
    matched = s_best < chi2.ppf(_MATCH_PROBABILITY, d)
    n_matched = int(np.count_nonzero(matched))
    if n_matched < max(cfg.min_points, n_par + 1):
        raise EstimationError(f"NDT: {n_matched} matched points, need {max(cfg.min_points, n_par + 1)}")
    jm, cm = jac[matched], inv_cov[best[matched]]
    info = np.einsum("nia,nij,njb->ab", jm, cm, jm)
    sigma2 = float(np.sum(s_best[matched]) / (d * n_matched - n_par))
    try:
        covariance = sigma2 * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        raise EstimationError("NDT: the matched points do not determine the pose") from None
    score = -cost(p, *pairs)[0] if pairs is not None else 0.0
    return NdtRegistration(
        _pose_matrix(p, d),
        p,
        covariance,
        n_ref,
        n_mov,
        int(means.shape[0]),
        n_matched,
        score,
        converged,
        iterations,
    )


@register_estimator("ndt")
class NdtEstimator:
    """Ego-motion from NDT registration of consecutive point clouds (stateful).

    :meth:`process_frame` registers the frame's point cloud against the previous frame's and
    returns the velocity of the displacement over the time between them; with no previous
    frame it registers the frame's own first and last chirp groups (see the module notes),
    or returns invalid with ``single_frame="invalid"``. :meth:`process_sequence` runs a list
    of frames from a clean state. Planar registration estimates vx, vy and the yaw rate; vz,
    pitch and roll rates are 0 with variance 1e6 (m/s)^2, (rad/s)^2. The covariance is the
    registration's (see :class:`NdtRegistration`) over dt^2 (first order in the rotation).

    Parameters
    ----------
    config : NdtConfig, optional
        Settings; default :class:`NdtConfig()`.
    **options
        Fields of :class:`NdtConfig`, as an alternative to ``config``.

    Raises
    ------
    ConfigError
        If both ``config`` and ``options`` are given or an option is invalid.
    """

    name: ClassVar[str]
    """Registered name (set by :func:`~radar_odom.egomotion.base.register_estimator`)."""

    def __init__(self, config: NdtConfig | None = None, **options: Any) -> None:
        self.config = build_config("NdtEstimator", NdtConfig, config, options)
        self._previous: PointCloud | None = None
        self._last_twist: NDArray[np.float64] | None = None

    def reset(self) -> None:
        """Forget the previous point cloud and motion."""
        self._previous = None
        self._last_twist = None

    def process_frame(self, frame: Frame) -> EgoMotion:
        """Register this frame's point cloud against the previous frame's (see the class notes).

        Parameters
        ----------
        frame : Frame
            Raw cube with its radar and array; its point cloud becomes the reference of the
            next call.

        Returns
        -------
        EgoMotion
            As :meth:`register_point_clouds` against the previous frame, at the midpoint of
            the two clouds' times; without a previous frame, the chirp-group registration or
            an invalid result (``single_frame``).

        Raises
        ------
        DataFormatError
            If ``frame`` is not a :class:`~radar_odom.frame.Frame`.
        ConfigError
            If the configured chirp group does not fit in the frame.
        """
        if not isinstance(frame, Frame):
            raise DataFormatError(f"NdtEstimator: expected a Frame, got {type(frame).__name__}")
        cfg = self.config
        try:
            cloud = point_cloud_from_frame(frame, cfg.point_cloud)
        except CellExtractionError as exc:
            self.reset()
            return EgoMotion.invalid(frame.start_time_s, exc.n_detections, str(exc), self.name)
        previous = self._previous
        self._previous = cloud
        if previous is not None:
            result = self.register_point_clouds(previous, cloud, self._last_twist)
            # The next registration starts from this motion (constant velocity); the poor
            # single-frame estimates never seed it.
            self._last_twist = result.twist if result.valid else None
            return result
        self._last_twist = None
        if cfg.single_frame == "chirp-groups":
            return self._chirp_groups(frame)
        return EgoMotion.invalid(cloud.time_s, len(cloud), "no previous frame to register against", self.name)

    def process_point_cloud(self, cloud: PointCloud) -> EgoMotion:
        """Register a user's point cloud against the previous one given (the first is invalid).

        Parameters
        ----------
        cloud : PointCloud
            Detections of the scan, with a ``time_s`` later than the previous cloud's.

        Returns
        -------
        EgoMotion
            As :meth:`register_point_clouds`; invalid for the first cloud.

        Raises
        ------
        DataFormatError
            If ``cloud`` is not a :class:`~radar_odom.egomotion.pointcloud.PointCloud`.
        """
        if not isinstance(cloud, PointCloud):
            raise DataFormatError(f"NdtEstimator: expected a PointCloud, got {type(cloud).__name__}")
        previous = self._previous
        if previous is None:
            result = EgoMotion.invalid(
                cloud.time_s, len(cloud), "no previous point cloud to register against", self.name
            )
        else:
            result = self.register_point_clouds(previous, cloud, self._last_twist)
        self._previous = cloud
        self._last_twist = result.twist if result.valid else None
        return result

    def process_sequence(self, frames: Iterable[Frame]) -> list[EgoMotion]:
        """One estimate per frame, from a clean state (the first frame as :meth:`process_frame` says).

        Parameters
        ----------
        frames : iterable of Frame
            Consecutive frames, in time order.

        Returns
        -------
        list of EgoMotion
            One per frame; the estimator keeps the last frame's state afterwards.

        Raises
        ------
        DataFormatError, ConfigError
            As :meth:`process_frame`.
        """
        self.reset()
        return [self.process_frame(f) for f in frames]

    def register_point_clouds(
        self, reference: PointCloud, moving: PointCloud, initial_twist: ArrayLike | None = None
    ) -> EgoMotion:
        """Velocity from registering ``moving`` (later) to ``reference`` (earlier); no state is kept.

        ``initial_twist`` (6,) [m/s, rad/s] starts the registration at ``exp(twist dt)``
        (e.g. the previous estimate); identity by default.

        Parameters
        ----------
        reference : PointCloud
            Earlier scan.
        moving : PointCloud
            Later scan (``moving.time_s > reference.time_s``).
        initial_twist : (6,) array, optional
            Body twist (v [m/s], omega [rad/s]) for the starting guess.

        Returns
        -------
        EgoMotion
            At the midpoint of the two times: ``se3_log(pose) / dt`` with ``dt`` the time
            between the clouds [s]; planar registration observes (vx, vy, wz), the others are
            0 with variance :data:`~radar_odom.egomotion.base.UNOBSERVED_VARIANCE`;
            covariance that of the registration over ``dt^2``. Invalid when the times do not
            increase or the registration fails.
        """
        cfg, d = self.config, self.config.dimensions
        dt = moving.time_s - reference.time_s
        t_mid = (reference.time_s + moving.time_s) / 2
        if not dt > 0:
            return EgoMotion.invalid(
                t_mid, len(moving), f"point cloud times do not increase (dt = {dt:.6g} s)", self.name
            )
        initial = None if initial_twist is None else se3_exp(np.asarray(initial_twist, dtype=np.float64) * dt)
        try:
            reg = ndt_register(reference.positions_m[:, :d], moving.positions_m[:, :d], cfg, initial)
        except EstimationError as exc:
            return EgoMotion.invalid(t_mid, len(moving), str(exc), self.name)
        twist = se3_log(reg.pose) / dt  # pose = exp(xi dt) for a constant body twist xi
        observed = (0, 1, 5) if d == 2 else (0, 1, 2, 3, 4, 5)
        if not np.all(np.isfinite(twist)):
            return EgoMotion.invalid(t_mid, reg.n_moving, "NDT registration diverged", self.name)
        diagnostics = {
            "mode": "scan-to-scan",
            "dt_s": dt,
            "n_reference": reg.n_reference,
            "n_moving": reg.n_moving,
            "n_components": reg.n_components,
            "n_matched": reg.n_matched,
            "score": reg.score,
            "converged": reg.converged,
            "iterations": reg.iterations,
        }
        return partial_ego_motion(
            t_mid,
            twist[list(observed)],
            reg.covariance / dt**2,
            observed,
            reg.n_moving,
            self.name,
            diagnostics,
        )

    def _chirp_groups(self, frame: Frame) -> EgoMotion:
        """Registration of the frame's first and last chirp groups."""
        n, length = frame.radar.n_chirps, self.config.group_length
        if length >= n:
            return EgoMotion.invalid(
                frame.start_time_s,
                0,
                f"group_length {length} leaves no second group in {n} chirps",
                self.name,
            )
        pc = self.config.point_cloud
        try:
            first = point_cloud_from_frame(frame, pc.with_group(0, length))
            last = point_cloud_from_frame(frame, pc.with_group(n - length, length))
        except CellExtractionError as exc:
            return EgoMotion.invalid(frame.start_time_s, exc.n_detections, str(exc), self.name)
        result = self.register_point_clouds(first, last)
        if result.valid:
            diagnostics = {**result.diagnostics, "mode": "chirp-groups", "groups": (0, n - length)}
            return EgoMotion(
                result.time_s,
                result.velocity_mps,
                result.angular_velocity_radps,
                result.covariance,
                result.n_detections,
                True,
                result.method,
                diagnostics,
            )
        return result

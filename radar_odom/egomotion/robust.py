"""Robust linear fitting over cells: hypotheses from minimal sets, then least squares on inliers.

Each cell k contributes a block of ``r`` equations ``A_k x = y_k`` (r = 1 for radial
velocities, r = 3 for direction rates). Hypotheses are solved from random minimal sets of
cells, all at once; the best hypothesis is chosen by inlier count (RANSAC, when a
threshold is given) or by the median residual (least median of squares, when not); the
estimate is the least-squares solution over the inliers, which are then recomputed with a
scale estimated from the inliers' residuals.

The Doppler-profile fit of the Kellner-style baselines, :func:`ransac_doppler_fit` (RANSAC on
the radial velocities ``v_r = -A v``, then least squares on the inliers) with its settings
:class:`RansacConfig`, lives here beside the other robust fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from radar_odom.errors import ConfigError, DataFormatError, EstimationError

__all__ = [
    "RobustFit",
    "robust_linear_fit",
    "plain_linear_fit",
    "least_squares",
    "RansacConfig",
    "ransac_doppler_fit",
]

_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True, eq=False)
class RobustFit:
    """Result of :func:`robust_linear_fit` (and :func:`plain_linear_fit`).

    Units follow the fitted quantity: for a velocity fit ``x`` is in [m/s], ``covariance``
    in [(m/s)^2], ``sigma`` and ``residuals`` in the unit of ``y``.
    """

    x: NDArray[np.float64]
    """(p,) estimate."""
    covariance: NDArray[np.float64]
    """(p, p) covariance ``sigma^2 (A^T A)^-1`` over the inliers."""
    inliers: NDArray[np.bool_]
    """(k,) cells used in the final fit."""
    sigma: float
    """Residual standard deviation per equation over the inliers (with weights, of the
    weighted residuals ``sqrt(w_k) r_k``)."""
    residuals: NDArray[np.float64]
    """(k,) residual norm of every cell at the estimate."""
    normal_matrix: NDArray[np.float64]
    """(p, p) ``A^T W A`` over the inliers (``A^T A`` without weights)."""


def least_squares(
    a: NDArray[np.float64], y: NDArray[np.float64], weights: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(Weighted) least squares over stacked blocks: a (k, r, p), y (k, r) -> (x, A^T W A).

    Parameters
    ----------
    a : (k, r, p) array
        Design blocks ``A_k``, one per cell (r equations each).
    y : (k, r) array
        Measurements ``y_k``.
    weights : (k,) array, optional
        Non-negative weight ``w_k`` of each cell's equations (e.g. its inverse variance);
        default all 1.

    Returns
    -------
    x : (p,) array
        Minimiser of ``sum_k w_k |A_k x - y_k|^2`` (minimum-norm when rank-deficient).
    normal : (p, p) array
        ``A^T W A`` of the stacked design.
    """
    p = a.shape[-1]
    if weights is not None:
        root = np.sqrt(np.asarray(weights, dtype=np.float64))
        a, y = a * root[:, None, None], y * root[:, None]
    flat_a = a.reshape(-1, p)
    normal = flat_a.T @ flat_a
    x = np.linalg.lstsq(flat_a, y.reshape(-1), rcond=None)[0]
    return x, normal


def _residual_norms(a: NDArray[np.float64], y: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Residual norm of each cell: a (k, r, p), y (k, r), x (..., p) -> (..., k)."""
    pred = np.einsum("krp,...p->...kr", a, x)
    return np.sqrt(np.sum((y - pred) ** 2, axis=-1))


def robust_linear_fit(
    a: NDArray[np.float64],
    y: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    min_cells: int,
    dof_per_cell: float,
    threshold: float | None = None,
    n_hypotheses: int = 200,
    inlier_sigmas: float = 3.0,
    weights: NDArray[np.float64] | None = None,
) -> RobustFit:
    """Fit ``A_k x = y_k`` robustly over cells.

    Parameters
    ----------
    a : (k, r, p) array
        Design blocks, one per cell.
    y : (k, r) array
        Measurements.
    rng : numpy Generator
        Draws the minimal sets (seeded by the caller, so fits are reproducible).
    min_cells : int
        Cells in a minimal set.
    dof_per_cell : float
        Independent equations per cell (for the residual variance), e.g. 2 for direction rates.
    threshold : float, optional
        RANSAC inlier threshold on a cell's residual norm; None for least median of squares.
    n_hypotheses : int
        Minimal sets drawn.
    inlier_sigmas : float
        Final inliers: residual norm below the chi quantile (with ``dof_per_cell`` degrees)
        of the same probability as ``inlier_sigmas`` standard deviations of one Gaussian, in
        units of a robust scale (the inliers' median residual over the chi median).
    weights : (k,) array, optional
        Weight of each cell in the least-squares steps (e.g. its inverse variance); the
        hypotheses and inlier tests use the unweighted residuals. Default all 1.

    Returns
    -------
    RobustFit
        (Weighted) least-squares estimate over the final inliers, its covariance
        ``sigma^2 (A^T W A)^-1`` with ``sigma^2 = sum w r^2 / (dof_per_cell n_in - p)``, the
        inlier mask and every cell's residual norm.

    Raises
    ------
    EstimationError
        Fewer cells than ``min_cells + 1`` or a degenerate design.
    """
    k, r, p = a.shape
    if k <= min_cells:
        raise EstimationError(f"robust fit needs more than {min_cells} cells, got {k}")
    # Hypotheses from minimal sets (with replacement across sets, distinct within a set).
    n_h = n_hypotheses
    keys = rng.random((n_h, k))
    sets = np.argpartition(keys, min_cells - 1, axis=1)[:, :min_cells]
    sa = a[sets].reshape(n_h, min_cells * r, p)
    sy = y[sets].reshape(n_h, min_cells * r)
    normal = np.einsum("hnp,hnq->hpq", sa, sa)
    rhs = np.einsum("hnp,hn->hp", sa, sy)
    # Degenerate sets: determinant tiny against the cube of the mean eigenvalue.
    scale3 = (np.trace(normal, axis1=1, axis2=2) / p) ** p
    cond_ok = np.abs(np.linalg.det(normal)) > 1e-10 * scale3
    if not np.any(cond_ok):
        raise EstimationError("robust fit: every minimal set is degenerate (cells are collinear)")
    hyp = np.linalg.solve(normal[cond_ok], rhs[cond_ok][..., None])[..., 0]
    res = _residual_norms(a, y, hyp)  # (h, k)
    if threshold is not None:
        scores = np.sum(res < threshold, axis=1)
        best = int(np.argmax(scores))
        inliers = res[best] < threshold
    else:
        med = np.median(res, axis=1)
        best = int(np.argmin(med))
        scale = _MAD_TO_SIGMA * (1 + 5 / max(k - p, 1)) * med[best] + 1e-300
        inliers = res[best] < 2.5 * scale
    if np.count_nonzero(inliers) <= min_cells:
        inliers = res[best] <= np.partition(res[best], min_cells)[min_cells]
    # Refine: least squares on the inliers, re-selected with a robust scale (median residual
    # of the inliers over the median of a chi distribution with dof_per_cell degrees).
    chi_median = float(np.sqrt(chi2.ppf(0.5, dof_per_cell)))
    cut = float(np.sqrt(chi2.ppf(chi2.cdf(inlier_sigmas**2, 1), dof_per_cell)))
    w = np.ones(k) if weights is None else np.asarray(weights, dtype=np.float64)
    for _ in range(5):
        x, _ = least_squares(a[inliers], y[inliers], w[inliers])
        resid = _residual_norms(a, y, x)
        # Least median of squares assumes most cells are good: its scale is the median over
        # all cells (Rousseeuw), with the small-sample factor; the median of the current
        # inliers alone would shrink with every pass. RANSAC allows a majority of outliers, so
        # its scale comes from the inliers.
        if threshold is None:
            scale = (1 + 5 / max(k - p, 1)) * float(np.median(resid)) / chi_median
        else:
            scale = float(np.median(resid[inliers])) / chi_median
        new = resid <= cut * max(scale, 1e-15)
        if np.count_nonzero(new) <= min_cells or np.array_equal(new, inliers):
            break
        inliers = new
    x, normal_in = least_squares(a[inliers], y[inliers], w[inliers])
    resid = _residual_norms(a, y, x)
    n_in = int(np.count_nonzero(inliers))
    sigma = float(np.sqrt(np.sum(w[inliers] * resid[inliers] ** 2) / max(dof_per_cell * n_in - p, 1)))
    try:
        cov = sigma**2 * np.linalg.inv(normal_in)
    except np.linalg.LinAlgError:
        raise EstimationError("robust fit: the inliers do not determine the solution") from None
    return RobustFit(x, cov, inliers, sigma, resid, normal_in)


def plain_linear_fit(
    a: NDArray[np.float64],
    y: NDArray[np.float64],
    *,
    dof_per_cell: float,
    weights: NDArray[np.float64] | None = None,
) -> RobustFit:
    """Least squares over all cells (no outlier rejection), in the form of :class:`RobustFit`.

    Parameters
    ----------
    a : (k, r, p) array
        Design blocks, one per cell.
    y : (k, r) array
        Measurements.
    dof_per_cell : float
        Independent equations per cell, for the residual variance
        ``sigma^2 = sum w r^2 / (dof_per_cell k - p)``.
    weights : (k,) array, optional
        Weight of each cell (e.g. its inverse variance); default all 1.

    Returns
    -------
    RobustFit
        Every cell an inlier.

    Raises
    ------
    EstimationError
        If ``A^T A`` is singular (the cells do not determine the solution).
    """
    k, _, p = a.shape
    w = np.ones(k) if weights is None else np.asarray(weights, dtype=np.float64)
    x, normal = least_squares(a, y, w)
    resid = _residual_norms(a, y, x)
    sigma = float(np.sqrt(np.sum(w * resid**2) / max(dof_per_cell * k - p, 1)))
    try:
        cov = sigma**2 * np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        raise EstimationError("least squares: the cells do not determine the solution") from None
    return RobustFit(x, cov, np.ones(k, dtype=bool), sigma, resid, normal)


_REFITS = 10
"""Least-squares passes at most, each re-selecting the inliers with the previous solution."""
_DEGENERATE_SET = 1e-6
"""A minimal set whose design determinant, over the product of its row norms, is below this is degenerate."""


@dataclass(frozen=True)
class RansacConfig:
    """RANSAC on the Doppler profile, then least squares on the inliers (the paper's settings).

    The iterations stop at ``max_iterations``, or earlier once ``N >= log(1 - p) / log(1 - w^s)``
    with p = ``confidence``, w the best inlier share so far and s the minimal set size (2 planar,
    3 in 3-D).

    **Decision (iterations)**: the paper's 10 iterations per scan at inlier probability 0.99 are
    what the planar model's 2-point sets need when 61 % of the points are static
    (``log(0.01) / log(1 - 0.61^2) = 9.9``). The 3-D model's 3-point sets need 18 for the same
    confidence at the same share, so by default (``max_iterations=None``) the cap is derived
    from ``confidence`` and ``design_inlier_share``: 10 planar, 18 in 3-D. With a fixed 10, a
    3-D fit misses the static set in about 9 % of scans with 40 % movers among the detections.

    Raises
    ------
    ConfigError
        If a probability is not in (0, 1), ``max_iterations`` is not a positive integer or
        None, a threshold is not positive and finite, or ``seed`` is negative.
    """

    confidence: float = 0.99
    """Probability that at least one minimal set holds inliers only (the paper's "inlier probability")."""
    max_iterations: int | None = None
    """Minimal sets drawn per scan at most; None: from ``confidence`` and ``design_inlier_share``
    (10 for the planar model, the paper's setting; 18 in 3-D)."""
    design_inlier_share: float = 0.61
    """Share of static points for which ``max_iterations=None`` reaches ``confidence``."""
    inlier_threshold_mps: float | None = None
    """Largest |v_r + u . v| of an inlier [m/s]; None: ``inlier_threshold_bins`` Doppler bins."""
    inlier_threshold_bins: float = 0.25
    """Default threshold in Doppler bins of the chirps used: 0.095 m/s for a 256-chirp Table I
    point cloud, 0.38 m/s for the 64-chirp groups of the proposed method. Static points of
    simulated case-A frames stay within 0.1 bin of the true velocity (sub-bin interpolation,
    angle errors); a quarter bin keeps them all and rejects targets moving faster than that."""
    seed: int = 0
    """Seed of the minimal sets (results are reproducible)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.confidence, (int, float)) and 0 < self.confidence < 1):
            raise ConfigError(f"RansacConfig.confidence must be in (0, 1), got {self.confidence!r}")
        n = self.max_iterations
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ConfigError(f"RansacConfig.max_iterations must be a positive integer or None, got {n!r}")
        if not (isinstance(self.design_inlier_share, (int, float)) and 0 < self.design_inlier_share < 1):
            raise ConfigError(
                f"RansacConfig.design_inlier_share must be in (0, 1), got {self.design_inlier_share!r}"
            )
        for name in ("inlier_threshold_mps", "inlier_threshold_bins"):
            value = getattr(self, name)
            if value is None and name == "inlier_threshold_mps":
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ConfigError(f"RansacConfig.{name} must be a positive finite number, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"RansacConfig.seed must be a non-negative integer, got {self.seed!r}")

    def iterations(self, set_size: int) -> int:
        """Cap on the minimal sets of ``set_size`` points (see ``max_iterations``).

        Parameters
        ----------
        set_size : int
            Points per minimal set s: 2 for the planar model, 3 in 3-D.

        Returns
        -------
        int
            ``max_iterations`` if set, else ``ceil(log(1 - p) / log(1 - w^s))`` with
            p = ``confidence`` and w = ``design_inlier_share`` (at least 1).
        """
        if self.max_iterations is not None:
            return self.max_iterations
        return max(
            1,
            math.ceil(
                math.log1p(-self.confidence) / math.log1p(-(self.design_inlier_share**set_size)) - 1e-9
            ),
        )

    def threshold_mps(self, velocity_resolution_mps: float | None) -> float:
        """The inlier threshold [m/s] for data with this Doppler bin (None: unknown).

        Parameters
        ----------
        velocity_resolution_mps : float or None
            Doppler bin ``lambda / (2 N T)`` of the data [m/s]; None when unknown.

        Returns
        -------
        float
            ``inlier_threshold_mps`` if set, else ``inlier_threshold_bins * velocity_resolution_mps``
            [m/s].

        Raises
        ------
        ConfigError
            If no explicit threshold is set and ``velocity_resolution_mps`` is None.
        """
        if self.inlier_threshold_mps is not None:
            return float(self.inlier_threshold_mps)
        if velocity_resolution_mps is None:
            raise ConfigError(
                "RansacConfig: the point cloud has no velocity_resolution_mps, so the inlier threshold "
                "cannot be derived from Doppler bins; set inlier_threshold_mps"
            )
        return float(self.inlier_threshold_bins * velocity_resolution_mps)


def ransac_doppler_fit(
    design: ArrayLike,
    radial_velocity_mps: ArrayLike,
    threshold_mps: float,
    rng: np.random.Generator,
    confidence: float = 0.99,
    max_iterations: int = 10,
) -> tuple[RobustFit, int]:
    """Fit ``v_r = -design @ v`` by RANSAC, then least squares on the inliers.

    Parameters
    ----------
    design : (k, p) array
        Each point's direction: ``(cos th cos ph, sin th cos ph, sin ph)`` for 3-D (p = 3), or
        ``(cos th, sin th)`` for the planar model (p = 2).
    radial_velocity_mps : (k,) array
        Range rates [m/s], positive receding.
    threshold_mps : float
        Inlier threshold on ``|v_r + design @ v|`` [m/s].
    rng : numpy Generator
        Draws the minimal sets of p points.
    confidence : float
        Stop once a static-only set has been drawn with this probability (given the best
        inlier share so far).
    max_iterations : int
        Minimal sets at most.

    Returns
    -------
    fit : RobustFit
        ``x`` the velocity (p,) [m/s] from least squares on the inliers (re-selected with the
        least-squares solution until they are stable, at most 10 passes); its covariance
        ``sigma^2 (A^T A)^-1`` over the inliers with ``sigma^2 = sum r^2 / (n_in - p)``; the
        inliers; the residuals ``|v_r + A v|``.
    iterations : int
        Minimal sets evaluated.

    Raises
    ------
    EstimationError
        Fewer than p + 1 points, every minimal set degenerate, or fewer than p + 1 inliers.
    DataFormatError
        ``design`` is not (k, p) or ``radial_velocity_mps`` is not (k,).
    """
    a = np.asarray(design, dtype=np.float64)
    vr = np.asarray(radial_velocity_mps, dtype=np.float64)
    if a.ndim != 2 or vr.shape != (a.shape[0],):
        raise DataFormatError(
            f"ransac_doppler_fit: design (k, p) and radial velocities (k,), got {a.shape}, {vr.shape}"
        )
    k, p = a.shape
    if k <= p:
        raise EstimationError(f"RANSAC needs more than {p} points, got {k}")
    y = -vr  # the model is linear in v: -v_r = A v
    # Minimal sets, all drawn at once (distinct points within a set).
    sets = np.argpartition(rng.random((max_iterations, k)), p - 1, axis=1)[:, :p]
    sa, sy = a[sets], y[sets]  # (n, p, p), (n, p)
    scale = np.prod(np.linalg.norm(sa, axis=2), axis=1)
    usable = np.abs(np.linalg.det(sa)) > _DEGENERATE_SET * np.maximum(scale, 1e-300)
    if not np.any(usable):
        raise EstimationError("RANSAC: every minimal set is degenerate (points in too few directions)")
    hyp = np.zeros((max_iterations, p))
    hyp[usable] = np.linalg.solve(sa[usable], sy[usable][..., None])[..., 0]
    counts = np.where(usable, np.sum(np.abs(y[None, :] - hyp @ a.T) < threshold_mps, axis=1), -1)
    # Adaptive stop: after j sets, the best inlier share w needs log(1 - p) / log(1 - w^s) sets.
    best_so_far = np.maximum.accumulate(counts)
    share = np.clip(best_so_far / k, 0.0, 1.0)
    with np.errstate(divide="ignore"):
        needed = np.where(
            share >= 1.0, 0.0, np.log1p(-confidence) / np.log1p(-np.minimum(share**p, 1 - 1e-16))
        )
    done = np.flatnonzero(np.arange(1, max_iterations + 1) >= needed)
    iterations = int(done[0]) + 1 if done.size else max_iterations
    best = int(np.argmax(counts[:iterations]))
    inliers = np.abs(y - a @ hyp[best]) < threshold_mps
    n_in = int(np.count_nonzero(inliers))
    if n_in <= p:
        raise EstimationError(
            f"RANSAC: best consensus of {n_in} points within {threshold_mps:.3g} m/s, need {p + 1}"
        )
    # Least squares on the inliers (robust.least_squares takes blocks of one equation per point),
    # the inliers re-selected with its solution until they no longer change: a minimal set's
    # hypothesis is noisy (three close directions amplify the Doppler noise), the fit is not.
    for _ in range(_REFITS):
        x, normal = least_squares(a[inliers][:, None, :], y[inliers][:, None])
        resid = np.abs(y - a @ x)
        refined = resid < threshold_mps
        if np.count_nonzero(refined) <= p or np.array_equal(refined, inliers):
            break
        inliers = refined
    n_in = int(np.count_nonzero(inliers))
    x, normal = least_squares(a[inliers][:, None, :], y[inliers][:, None])
    resid = np.abs(y - a @ x)
    sigma = float(np.sqrt(np.sum(resid[inliers] ** 2) / max(n_in - p, 1)))
    try:
        cov = sigma**2 * np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        raise EstimationError("least squares: the inliers do not determine the velocity") from None
    return RobustFit(x, cov, inliers, sigma, resid, normal), iterations

"""Robust linear fitting over cells: hypotheses from minimal sets, then least squares on inliers.

Each cell k contributes a block of ``r`` equations ``A_k x = y_k`` (r = 1 for radial
velocities, r = 3 for direction rates). Hypotheses are solved from random minimal sets of
cells, all at once; the best hypothesis is chosen by inlier count (RANSAC, when a
threshold is given) or by the median residual (least median of squares, when not); the
estimate is the least-squares solution over the inliers, which are then recomputed with a
scale estimated from the inliers' residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from radar_odom.errors import EstimationError

__all__ = ["RobustFit", "robust_linear_fit", "plain_linear_fit", "least_squares"]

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

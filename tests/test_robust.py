"""Robust and plain linear fits over cells against known truth: outliers, covariance, degeneracy."""

import numpy as np
import pytest

from radar_odom import EstimationError
from radar_odom.egomotion.robust import RobustFit, least_squares, plain_linear_fit, robust_linear_fit
from radar_odom.egomotion.rotation import skew
from radar_odom.scene import directions

SIGMA_MPS = 1e-3  # inlier noise of a radial velocity
SIGMA_RADPS = 1e-3  # inlier noise of a direction rate, per tangent axis
TRUE_V = np.array([8.0, -1.5, 0.6])
TRUE_OMEGA = np.array([0.12, -0.25, 0.4])


def _front_directions(rng: np.random.Generator, k: int) -> np.ndarray:
    """(k, 3) unit vectors in a radar's field of view (azimuth +-60 deg, elevation +-40 deg)."""
    return directions(rng.uniform(-np.pi / 3, np.pi / 3, k), rng.uniform(-0.7, 0.7, k))


def _tangent(u: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Components of ``vectors`` perpendicular to the unit vectors ``u`` (both (k, 3))."""
    return vectors - np.sum(vectors * u, axis=1, keepdims=True) * u


def _radial_system(rng, k, outlier_fraction, sigma=SIGMA_MPS):
    """r = 1 blocks ``u_k . v = y_k`` with gross outliers uniform in +-2 m/s on a random subset."""
    u = _front_directions(rng, k)
    a = u[:, None, :]
    y = (u @ TRUE_V + sigma * rng.standard_normal(k))[:, None]
    outlier = np.zeros(k, dtype=bool)
    outlier[rng.choice(k, round(outlier_fraction * k), replace=False)] = True
    y[outlier, 0] += rng.uniform(-2.0, 2.0, np.count_nonzero(outlier))
    return a, y, ~outlier


def _rate_system(rng, k, outlier_fraction, sigma=SIGMA_RADPS):
    """r = 3 blocks ``[u]_x omega = y`` (two independent equations per cell, noise in the tangent plane)."""
    u = _front_directions(rng, k)
    a = skew(u)
    y = a @ TRUE_OMEGA + _tangent(u, sigma * rng.standard_normal((k, 3)))
    outlier = np.zeros(k, dtype=bool)
    outlier[rng.choice(k, round(outlier_fraction * k), replace=False)] = True
    y[outlier] += _tangent(u[outlier], rng.uniform(-2.0, 2.0, (np.count_nonzero(outlier), 3)))
    return a, y, ~outlier


def _ideal_std(a: np.ndarray, inliers: np.ndarray, sigma: float) -> np.ndarray:
    """Per-axis standard deviation of least squares over the true inliers: sigma sqrt(diag (A^T A)^-1)."""
    flat = a[inliers].reshape(-1, a.shape[-1])
    return sigma * np.sqrt(np.diag(np.linalg.inv(flat.T @ flat)))


@pytest.mark.parametrize("outlier_fraction", [0.4, 0.6])
def test_ransac_recovers_velocity_through_gross_outliers(outlier_fraction):
    rng = np.random.default_rng(11)
    k = 300
    a, y, true_inliers = _radial_system(rng, k, outlier_fraction)
    fit = robust_linear_fit(a, y, np.random.default_rng(5), min_cells=3, dof_per_cell=1, threshold=0.03)
    assert isinstance(fit, RobustFit)
    # ~5 sigma / sqrt(n) per axis, with the n and geometry of the true inliers.
    tolerance = 5 * _ideal_std(a, true_inliers, SIGMA_MPS)
    assert np.all(np.abs(fit.x - TRUE_V) < tolerance)
    # Plain least squares swallows the outliers and is off by far more.
    plain = plain_linear_fit(a, y, dof_per_cell=1)
    assert np.linalg.norm(plain.x - TRUE_V) > 20 * np.linalg.norm(tolerance)
    # The inlier mask finds the true inliers (recall) and little else (precision).
    hits = np.count_nonzero(fit.inliers & true_inliers)
    assert hits / np.count_nonzero(true_inliers) > 0.95
    assert hits / np.count_nonzero(fit.inliers) > 0.95
    # The reported scale is the inlier noise.
    assert fit.sigma == pytest.approx(SIGMA_MPS, rel=0.2)
    assert fit.residuals.shape == (k,)


def test_least_median_of_squares_recovers_angular_velocity_from_direction_rates():
    rng = np.random.default_rng(12)
    k = 150
    a, y, true_inliers = _rate_system(rng, k, 0.3)
    fit = robust_linear_fit(a, y, np.random.default_rng(6), min_cells=2, dof_per_cell=2, threshold=None)
    tolerance = 5 * _ideal_std(a, true_inliers, SIGMA_RADPS)
    assert np.all(np.abs(fit.x - TRUE_OMEGA) < tolerance)
    hits = np.count_nonzero(fit.inliers & true_inliers)
    assert hits / np.count_nonzero(true_inliers) > 0.95
    assert hits / np.count_nonzero(fit.inliers) > 0.95
    assert fit.sigma == pytest.approx(SIGMA_RADPS, rel=0.2)
    plain = plain_linear_fit(a, y, dof_per_cell=2)
    assert np.linalg.norm(plain.x - TRUE_OMEGA) > 20 * np.linalg.norm(tolerance)


def _z_scores(system, fit_kwargs, k, n_reps=200):
    """(n_reps, 3) z-scores of the robust and of the plain fit over seeded noise-only repetitions."""
    rng = np.random.default_rng(13)
    z_robust, z_plain = [], []
    for rep in range(n_reps):
        a, y, _ = system(rng, k, 0.0)
        truth = TRUE_V if a.shape[1] == 1 else TRUE_OMEGA
        fit = robust_linear_fit(a, y, np.random.default_rng(rep), **fit_kwargs)
        plain = plain_linear_fit(a, y, dof_per_cell=fit_kwargs["dof_per_cell"])
        z_robust.append((fit.x - truth) / np.sqrt(np.diag(fit.covariance)))
        z_plain.append((plain.x - truth) / np.sqrt(np.diag(plain.covariance)))
    return np.array(z_robust), np.array(z_plain)


def _assert_calibrated(z):
    # 200 repetitions: the RMS of a unit z-score is 1 +- 0.05, so [0.8, 1.25] is a 4-sigma band.
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.8) & (rms < 1.25)), rms
    assert np.all(np.abs(np.mean(z, axis=0)) < 4 / np.sqrt(z.shape[0]))  # unbiased


@pytest.mark.parametrize(
    ("system", "fit_kwargs"),
    [
        # As the pipeline uses them: RANSAC for radial velocities, LMedS for direction rates.
        (_radial_system, {"min_cells": 3, "dof_per_cell": 1, "threshold": 0.03}),
        (_radial_system, {"min_cells": 3, "dof_per_cell": 1, "threshold": 5 * SIGMA_MPS}),
        (_rate_system, {"min_cells": 2, "dof_per_cell": 2, "threshold": None}),
        (_rate_system, {"min_cells": 2, "dof_per_cell": 2, "threshold": 5 * SIGMA_RADPS}),
    ],
    ids=["r1-ransac-0.03", "r1-ransac-5sigma", "r3-lmeds", "r3-ransac"],
)
def test_covariance_is_calibrated(system, fit_kwargs):
    z_robust, z_plain = _z_scores(system, fit_kwargs, k=40)
    _assert_calibrated(z_robust)
    _assert_calibrated(z_plain)


def test_covariance_is_calibrated_for_lmeds_radial_velocities():
    # Least median of squares with r = 1 used to keep a trimmed subset of the true inliers
    # (its scale was the median of the current inliers only): z-score RMS ~1.3 at k = 40 and
    # ~2.5 at k = 20. With the scale from all cells it is ~1.1 at k = 40; at k = 20 it is still
    # ~1.2-1.26 (as RANSAC), the cost of trimming at 3 sigma with a scale from 20 residuals.
    z_robust, _ = _z_scores(_radial_system, {"min_cells": 3, "dof_per_cell": 1, "threshold": None}, k=40)
    _assert_calibrated(z_robust)


def test_least_squares_solves_stacked_blocks(rng):
    a = rng.standard_normal((10, 3, 4))
    x_true = rng.standard_normal(4)
    x, normal = least_squares(a, a @ x_true)
    np.testing.assert_allclose(x, x_true, rtol=1e-10, atol=1e-12)
    flat = a.reshape(-1, 4)
    np.testing.assert_allclose(normal, flat.T @ flat, rtol=1e-12)


def test_robust_fit_does_not_modify_its_inputs():
    a, y, _ = _radial_system(np.random.default_rng(14), 50, 0.3)
    a0, y0 = a.copy(), y.copy()
    robust_linear_fit(a, y, np.random.default_rng(0), min_cells=3, dof_per_cell=1, threshold=0.03)
    np.testing.assert_array_equal(a, a0)
    np.testing.assert_array_equal(y, y0)


@pytest.mark.parametrize("threshold", [0.03, None])
def test_collinear_cells_raise(threshold):
    # Every cell sees the same direction: u . v fixes one component of v only.
    u = np.tile(directions(0.3, 0.1), (20, 1))
    a = u[:, None, :]
    y = (u @ TRUE_V)[:, None]
    with pytest.raises(EstimationError, match="degenerate"):
        robust_linear_fit(a, y, np.random.default_rng(0), min_cells=3, dof_per_cell=1, threshold=threshold)


def test_coplanar_directions_raise():
    # All directions in the horizontal plane: the vertical component is unobservable.
    u = directions(np.linspace(-1.0, 1.0, 25), np.zeros(25))
    with pytest.raises(EstimationError, match="degenerate"):
        robust_linear_fit(
            u[:, None, :], (u @ TRUE_V)[:, None], np.random.default_rng(0), min_cells=3, dof_per_cell=1
        )


@pytest.mark.parametrize(("k", "min_cells"), [(3, 3), (2, 3), (2, 2)])
def test_too_few_cells_raise(k, min_cells):
    u = _front_directions(np.random.default_rng(1), k)
    with pytest.raises(EstimationError, match=f"more than {min_cells} cells, got {k}"):
        robust_linear_fit(
            u[:, None, :],
            (u @ TRUE_V)[:, None],
            np.random.default_rng(0),
            min_cells=min_cells,
            dof_per_cell=1,
        )


def test_plain_fit_of_collinear_cells_raises():
    u = np.tile(np.array([1.0, 0.0, 0.0]), (20, 1))
    with pytest.raises(EstimationError, match="do not determine"):
        plain_linear_fit(u[:, None, :], (u @ TRUE_V)[:, None], dof_per_cell=1)


def test_same_seed_same_fit():
    a, y, _ = _radial_system(np.random.default_rng(15), 120, 0.5)
    kwargs = {"min_cells": 3, "dof_per_cell": 1, "threshold": 0.03, "n_hypotheses": 50}
    first = robust_linear_fit(a, y, np.random.default_rng(99), **kwargs)
    second = robust_linear_fit(a, y, np.random.default_rng(99), **kwargs)
    np.testing.assert_array_equal(first.x, second.x)
    np.testing.assert_array_equal(first.inliers, second.inliers)
    np.testing.assert_array_equal(first.covariance, second.covariance)
    assert first.sigma == second.sigma


def test_weighted_fit_is_the_closed_form():
    """With weights, the final least squares is (A^T W A)^-1 A^T W y over the inliers, and sigma
    the weighted residual scale (exact to rounding); weights of one scale leave x unchanged."""
    rng = np.random.default_rng(4)
    k = 40
    u = rng.standard_normal((k, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x_true = np.array([1.0, -2.0, 0.5])
    noise_std = rng.uniform(1e-3, 1e-2, k)
    y = u @ x_true + noise_std * rng.standard_normal(k)
    w = 1 / noise_std**2
    fit = robust_linear_fit(u[:, None, :], y[:, None], np.random.default_rng(0), min_cells=3, dof_per_cell=1.0,
                            threshold=0.05, weights=w)
    a, yy, ww = u[fit.inliers], y[fit.inliers], w[fit.inliers]
    normal = a.T @ (a * ww[:, None])
    expected = np.linalg.solve(normal, a.T @ (ww * yy))
    np.testing.assert_allclose(fit.x, expected, rtol=1e-10)
    np.testing.assert_allclose(fit.normal_matrix, normal, rtol=1e-12)
    sigma = np.sqrt(np.sum(ww * (yy - a @ expected) ** 2) / (a.shape[0] - 3))
    assert fit.sigma == pytest.approx(sigma, rel=1e-10)
    # Inverse-variance weights give a scale near 1 and a covariance that covers the error.
    assert 0.5 < fit.sigma < 1.5
    e = fit.x - x_true
    assert e @ np.linalg.solve(fit.covariance, e) < 16.27  # chi^2(3) 99.9 %
    scaled = robust_linear_fit(u[:, None, :], y[:, None], np.random.default_rng(0), min_cells=3, dof_per_cell=1.0,
                               threshold=0.05, weights=7 * w)
    np.testing.assert_allclose(scaled.x, fit.x, rtol=1e-10)
    np.testing.assert_allclose(scaled.covariance, fit.covariance, rtol=1e-8)
    plain = plain_linear_fit(u[:, None, :], y[:, None], dof_per_cell=1.0, weights=w)
    np.testing.assert_allclose(plain.x, np.linalg.solve(u.T @ (u * w[:, None]), u.T @ (w * y)), rtol=1e-10)

"""Rotation stage against exact rigid motion: Kabsch, Euler rates, the direction-rate system."""

import numpy as np
import pytest

from radar_odom import ConstantTwistMotion
from radar_odom.egomotion.rotation import direction_rate_system, kabsch, kabsch_rates, skew
from radar_odom.motion import hat, rotation_to_euler, so3_exp

DT_S = 3.84e-3  # 192 chirps of 20 us: the separation of two chirp groups


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    axis = rng.standard_normal(3)
    return so3_exp(rng.uniform(0.3, 3.0) * axis / np.linalg.norm(axis))


def _static_scene(rng: np.random.Generator, k: int) -> np.ndarray:
    """(k, 3) world points in front of the radar, 5 to 40 m away."""
    az, el = rng.uniform(-1.0, 1.0, k), rng.uniform(-0.5, 0.5, k)
    r = rng.uniform(5.0, 40.0, k)
    return r[:, None] * np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)], axis=1)


def _seen_from(motion: ConstantTwistMotion, world: np.ndarray, t_s: float) -> np.ndarray:
    """Radar-frame coordinates ``R_t^T (x - t_t)`` of world points at time t."""
    pose = motion.poses([t_s])[0]
    return (world - pose[:3, 3]) @ pose[:3, :3]


def test_kabsch_recovers_rotation_exactly(rng):
    r_true = _random_rotation(rng)
    p0 = rng.standard_normal((12, 3)) * 10
    p1 = p0 @ r_true.T + np.array([3.0, -7.0, 1.5])
    r = kabsch(p0, p1)
    np.testing.assert_allclose(r, r_true, atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_kabsch_ignores_zero_weighted_points(rng):
    r_true = _random_rotation(rng)
    p0 = rng.standard_normal((10, 3))
    p1 = p0 @ r_true.T + 2.0
    p1[:3] += rng.standard_normal((3, 3))  # corrupted correspondences, weighted out
    weights = np.r_[np.zeros(3), np.ones(7)]
    np.testing.assert_allclose(kabsch(p0, p1, weights), r_true, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_kabsch_coplanar_points_give_a_rotation(seed):
    # Points in a plane: H has a zero singular value, so the plain SVD answer V U^T can be
    # either the rotation or its mirror image through the plane; the fix must pick the rotation.
    rng = np.random.default_rng(seed)
    r_true = _random_rotation(rng)
    p0 = np.c_[rng.standard_normal((8, 2)) * 5, np.full(8, 2.0)]
    p1 = p0 @ r_true.T - 1.0
    r = kabsch(p0, p1)
    np.testing.assert_allclose(r, r_true, atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_coplanar_seeds_include_plain_svd_reflections():
    # Guards the test above: some of its seeds do need the reflection fix.
    signs = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        r_true = _random_rotation(rng)
        p0 = np.c_[rng.standard_normal((8, 2)) * 5, np.full(8, 2.0)]
        h = (p0 - p0.mean(axis=0)).T @ (p0 @ r_true.T - (p0 @ r_true.T).mean(axis=0))
        u, _, vt = np.linalg.svd(h)
        signs.append(np.sign(np.linalg.det(vt.T @ u.T)))
    assert -1.0 in signs and 1.0 in signs


def test_kabsch_fixes_a_reflection():
    # Octahedron with distinct spreads a > b > c along the axes, mirrored through the xy plane
    # and rotated: H = diag(a, b, -c) R0^T, so the plain SVD solution V U^T = R0 diag(1, 1, -1)
    # is a reflection, and the best rotation is R0 (the flip is along the smallest spread).
    r0 = so3_exp([0.4, -0.7, 1.1])
    spreads = np.array([5.0, 3.0, 0.5])
    p0 = np.vstack([np.diag(spreads), -np.diag(spreads)])
    p1 = (p0 @ np.diag([1.0, 1.0, -1.0])) @ r0.T + np.array([1.0, 2.0, 3.0])
    h = (p0 - p0.mean(axis=0)).T @ (p1 - p1.mean(axis=0))
    u, _, vt = np.linalg.svd(h)
    assert np.linalg.det(vt.T @ u.T) == pytest.approx(-1.0)  # the fix is needed here
    r = kabsch(p0, p1)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r, r0, atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("rate_radps", [-0.6, 0.25])
def test_kabsch_rates_recover_single_axis_rotation(rng, axis, rate_radps):
    omega = np.zeros(3)
    omega[axis] = rate_radps
    motion = ConstantTwistMotion([9.0, -0.8, 0.3], omega)
    world = _static_scene(rng, 30)
    rates = kabsch_rates(_seen_from(motion, world, 0.0), _seen_from(motion, world, DT_S), DT_S)
    np.testing.assert_allclose(rates, omega, atol=1e-6)


def test_kabsch_rates_are_euler_angles_of_the_relative_rotation(rng):
    # Eq. 29-30: rates are the Euler angles of the rotation over dt divided by dt. For a turn
    # about several axes at once these differ from omega at second order, |omega|^2 dt / 2.
    omega = np.array([0.2, -0.3, 0.5])
    motion = ConstantTwistMotion([9.0, -0.8, 0.3], omega)
    world = _static_scene(rng, 30)
    rates = kabsch_rates(_seen_from(motion, world, 0.0), _seen_from(motion, world, DT_S), DT_S)
    np.testing.assert_allclose(rates, rotation_to_euler(so3_exp(omega * DT_S)) / DT_S, atol=1e-9)
    second_order = np.linalg.norm(omega) ** 2 * DT_S / 2
    assert np.max(np.abs(rates - omega)) < second_order
    # A slow turn (|omega|^2 dt / 2 < 1e-6 rad/s) is within 1e-6 rad/s of omega.
    slow = np.array([0.01, -0.012, 0.015])
    motion = ConstantTwistMotion([9.0, -0.8, 0.3], slow)
    rates = kabsch_rates(_seen_from(motion, world, 0.0), _seen_from(motion, world, DT_S), DT_S)
    np.testing.assert_allclose(rates, slow, atol=1e-6)


def _direction_rate_scene(rng, omega, velocity, k=60):
    motion = ConstantTwistMotion(velocity, omega)
    world = _static_scene(rng, k)
    p0, p1 = _seen_from(motion, world, 0.0), _seen_from(motion, world, DT_S)
    r0, r1 = np.linalg.norm(p0, axis=1), np.linalg.norm(p1, axis=1)
    return p0 / r0[:, None], p1 / r1[:, None], (r0 + r1) / 2


@pytest.mark.parametrize(
    ("omega", "velocity"),
    [
        ([0.0, 0.0, 0.5], [10.0, 0.0, 0.0]),
        ([0.2, -0.3, 0.4], [8.0, -1.5, 0.6]),
        ([-0.5, 0.1, -0.2], [-3.0, 5.0, 1.0]),
    ],
)
def test_direction_rate_system_recovers_angular_velocity(rng, omega, velocity):
    omega = np.array(omega)
    u0, u1, ranges = _direction_rate_scene(rng, omega, np.array(velocity))
    a, y, _ = direction_rate_system(u0, u1, ranges, np.array(velocity), DT_S)
    estimate = np.linalg.lstsq(a.reshape(-1, 3), y.reshape(-1), rcond=None)[0]
    # Central differences over dt: the error is O(dt^2), far below the 1e-3 rad/s budget.
    np.testing.assert_allclose(estimate, omega, atol=1e-4)
    # Sign convention: a static point turns against the radar, du/dt = -P v / R - omega x u.
    wrong = np.linalg.lstsq(a.reshape(-1, 3), -y.reshape(-1), rcond=None)[0]
    assert np.linalg.norm(wrong - omega) > np.linalg.norm(omega)


def test_direction_rate_system_needs_the_velocity_term(rng):
    # Without P v / R the translation leaks into omega: 10 m/s at 5-40 m is ~0.5 rad/s of parallax.
    omega, velocity = np.array([0.0, 0.0, 0.3]), np.array([10.0, 0.0, 0.0])
    u0, u1, ranges = _direction_rate_scene(rng, omega, velocity)
    a, y, _ = direction_rate_system(u0, u1, ranges, np.zeros(3), DT_S)
    estimate = np.linalg.lstsq(a.reshape(-1, 3), y.reshape(-1), rcond=None)[0]
    assert np.linalg.norm(estimate - omega) > 1e-2


def test_direction_rate_jacobian_matches_central_differences(rng):
    u0, u1, ranges = _direction_rate_scene(rng, np.array([0.2, -0.3, 0.4]), np.array([8.0, -1.5, 0.6]), k=15)
    v = np.array([7.0, -1.0, 0.5])
    _, _, dy_dv = direction_rate_system(u0, u1, ranges, v, DT_S)
    step = 1e-3
    numerical = np.empty_like(dy_dv)
    for j in range(3):
        e = np.zeros(3)
        e[j] = step
        y_plus = direction_rate_system(u0, u1, ranges, v + e, DT_S)[1]
        y_minus = direction_rate_system(u0, u1, ranges, v - e, DT_S)[1]
        numerical[:, :, j] = (y_plus - y_minus) / (2 * step)
    np.testing.assert_allclose(dy_dv, numerical, rtol=1e-6, atol=1e-9)


def test_direction_rate_system_does_not_modify_inputs(rng):
    u0, u1, ranges = _direction_rate_scene(rng, np.array([0.1, 0.0, 0.2]), np.array([5.0, 0.0, 0.0]), k=5)
    copies = [x.copy() for x in (u0, u1, ranges)]
    direction_rate_system(u0, u1, ranges, np.array([5.0, 0.0, 0.0]), DT_S)
    for before, after in zip(copies, (u0, u1, ranges)):
        np.testing.assert_array_equal(before, after)


def test_skew_is_the_cross_product(rng):
    w, x = rng.standard_normal((20, 3)), rng.standard_normal((20, 3))
    np.testing.assert_allclose(skew(w) @ x[:, :, None], np.cross(w, x)[:, :, None], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(skew(w), -np.swapaxes(skew(w), 1, 2))
    np.testing.assert_array_equal(skew(w)[3], hat(w[3]))
    assert skew(w[0]).shape == (3, 3)

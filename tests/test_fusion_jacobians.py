"""Every analytic Jacobian of the fusion package against a central-difference derivative."""

from functools import partial

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative11, numericalDerivative21, numericalDerivative22

from radar_odom.fusion.base import adjoint, radar_to_body_twist, se3_right_jacobian
from radar_odom.fusion.ekf import (
    ekf_measurement,
    ekf_measurement_jacobian,
    ekf_reset_jacobian,
    ekf_transition_jacobian,
)
from radar_odom.fusion.graph import (
    error_body_velocity,
    error_constant_twist,
    to_gtsam_twist,
)
from radar_odom.motion import ConstantTwistMotion, se3_exp, se3_log

RNG_SEED = 7


def _central(f, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.column_stack(cols)


def _random_pose(rng, scale=1.0):
    return gtsam.Pose3.Expmap(rng.normal(size=6) * scale)




def _eval(err, keys, values, with_jac):
    class _This:
        def keys(self):
            return keys

    jac = [None] * len(keys) if with_jac else None
    e = err(_This(), values, jac)
    return e, jac


def test_body_velocity_factor_jacobians():
    rng = np.random.default_rng(RNG_SEED)
    pose, vel, meas = _random_pose(rng), rng.normal(size=3) * 5, rng.normal(size=3)
    err = partial(error_body_velocity, meas)

    def h(p, v):
        values = gtsam.Values()
        values.insert(0, p)
        values.insert(1, np.asarray(v))
        return _eval(err, [0, 1], values, False)[0]

    values = gtsam.Values()
    values.insert(0, pose)
    values.insert(1, vel)
    _, jac = _eval(err, [0, 1], values, True)
    np.testing.assert_allclose(jac[0], numericalDerivative21(h, pose, vel), atol=1e-7)
    np.testing.assert_allclose(jac[1], numericalDerivative22(h, pose, vel), atol=1e-7)


@pytest.mark.parametrize("index", [0, 1, 2])
def test_constant_twist_factor_jacobians(index):
    rng = np.random.default_rng(RNG_SEED + index)
    poses = [_random_pose(rng)]
    for _ in range(2):
        poses.append(poses[-1].compose(gtsam.Pose3.Expmap(rng.normal(size=6) * 0.2)))
    err = partial(error_constant_twist, (0.02, 0.025))

    def values_with(p):
        values = gtsam.Values()
        for k, q in enumerate(poses):
            values.insert(k, p if k == index else q)
        return values

    _, jac = _eval(err, [0, 1, 2], values_with(poses[index]), True)
    num = numericalDerivative11(lambda p: _eval(err, [0, 1, 2], values_with(p), False)[0], poses[index])
    np.testing.assert_allclose(jac[index], num, rtol=1e-5, atol=1e-5)


def test_se3_right_jacobian_matches_numeric():
    rng = np.random.default_rng(RNG_SEED)
    xi = rng.normal(size=6) * 0.5
    num = _central(lambda d: se3_log(np.linalg.inv(se3_exp(xi)) @ se3_exp(xi + d)), np.zeros(6))
    np.testing.assert_allclose(se3_right_jacobian(xi), num, atol=1e-8)


def test_ekf_transition_jacobian_matches_numeric():
    rng = np.random.default_rng(RNG_SEED)
    pose = se3_exp(rng.normal(size=6))
    xi = np.array([9.0, 0.3, -0.1, 0.02, -0.05, 0.4])
    dt = 1 / 54

    def predict(x):
        delta, twist = x[:6], x[6:]
        new_nominal = pose @ se3_exp(xi * dt)
        new = pose @ se3_exp(delta) @ se3_exp(twist * dt)
        return np.concatenate([se3_log(np.linalg.inv(new_nominal) @ new), twist])

    num = _central(predict, np.concatenate([np.zeros(6), xi]), eps=1e-4)  # se3_log loses digits below 1e-5
    np.testing.assert_allclose(ekf_transition_jacobian(xi, dt), num, atol=1e-7)


def test_ekf_measurement_jacobian_matches_numeric():
    x = np.random.default_rng(RNG_SEED).normal(size=12)
    np.testing.assert_allclose(ekf_measurement_jacobian(x), _central(ekf_measurement, x), atol=1e-9)


def test_ekf_reset_jacobian_matches_numeric():
    """New error after folding delta_hat into the nominal pose, as a function of the old error."""
    rng = np.random.default_rng(RNG_SEED)
    delta_hat = rng.normal(size=6) * 0.3  # large enough that J_r differs from I by ~0.15
    xi = rng.normal(size=6)

    def reset(x):
        new = se3_log(np.linalg.inv(se3_exp(delta_hat)) @ se3_exp(x[:6]))
        return np.concatenate([new, x[6:]])

    num = _central(reset, np.concatenate([delta_hat, xi]), eps=1e-5)
    g = ekf_reset_jacobian(delta_hat)
    np.testing.assert_allclose(g, num, atol=1e-7)
    assert np.abs(g - np.eye(12)).max() > 0.05  # the identity (no reset) would fail the check above


def test_radar_to_body_twist_matches_finite_differences():
    """A body with a constant twist: the radar twist from finite differences of radar poses."""
    t_br = se3_exp([1.5, -0.6, 0.4, 0.1, 0.05, 0.4])
    body = ConstantTwistMotion([8.0, 0.3, -0.2], [0.05, -0.02, 0.3], se3_exp([1, 2, 3, 0.1, 0.2, 0.3]))
    h = 0.05  # exact for a constant twist at any step; a larger step avoids se3_log round-off
    radar = [p @ t_br for p in body.poses([1.0 - h, 1.0 + h])]
    xi_r = se3_log(np.linalg.inv(radar[0]) @ radar[1]) / (2 * h)
    xi_b, cov_b = radar_to_body_twist(xi_r, np.eye(6), t_br)
    np.testing.assert_allclose(xi_b, body.twist, atol=1e-6)
    omega_b = t_br[:3, :3] @ xi_r[3:]  # omega_b = R_br omega_r, v_b = R_br v_r + p_br x omega_b
    np.testing.assert_allclose(xi_b[:3], t_br[:3, :3] @ xi_r[:3] + np.cross(t_br[:3, 3], omega_b), atol=1e-9)
    np.testing.assert_allclose(cov_b, adjoint(t_br) @ adjoint(t_br).T, atol=1e-12)


def test_gtsam_twist_order_matches_expmap():
    xi = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(gtsam.Pose3.Expmap(to_gtsam_twist(xi)).matrix(), se3_exp(xi), atol=1e-12)

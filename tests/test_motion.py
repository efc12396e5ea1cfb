import numpy as np
import pytest

from radar_odom import ConfigError, ConstantTwistMotion, PiecewiseTwistTrajectory
from radar_odom.motion import (
    euler_to_rotation,
    hat,
    rotation_to_euler,
    se3_exp,
    se3_log,
    so3_exp,
    so3_log,
)


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-3, 0.5, 3.0])
def test_se3_exp_log_round_trip(rng, scale):
    xi = rng.normal(size=6) * scale
    xi[3:] = np.clip(xi[3:], -1.0, 1.0)
    np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=1e-10)


def test_so3_log_near_pi():
    w = np.array([0.0, 0.0, np.pi - 1e-6])
    np.testing.assert_allclose(so3_log(so3_exp(w)), w, atol=1e-6)


def test_euler_eq8_and_eq29_round_trip(rng):
    for _ in range(20):
        angles = rng.uniform(-1.2, 1.2, 3)
        r = euler_to_rotation(*angles)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rotation_to_euler(r), angles, atol=1e-12)
    # Rz(yaw) alone turns x into y for yaw = 90 deg
    np.testing.assert_allclose(euler_to_rotation(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_constant_twist_keeps_body_velocity(rng):
    v, w = np.array([1.0, 12.0, -2.0]), np.deg2rad([10.0, -15.0, 14.0])
    motion = ConstantTwistMotion(v, w)
    t, dt = 0.3, 1e-6
    p = motion.poses([t - dt, t, t + dt])
    # d/dt T = T [xi]^: body velocity R^T dp/dt equals v, R^T dR/dt equals [w]x
    dp = (p[2, :3, 3] - p[0, :3, 3]) / (2 * dt)
    dr = (p[2, :3, :3] - p[0, :3, :3]) / (2 * dt)
    np.testing.assert_allclose(p[1, :3, :3].T @ dp, v, rtol=1e-7)
    np.testing.assert_allclose(p[1, :3, :3].T @ dr, hat(w), atol=1e-7)


def test_piecewise_trajectory_matches_segment_motions(rng):
    times = np.array([0.0, 0.1, 0.25, 0.4])
    twists = rng.normal(size=(3, 6))
    traj = PiecewiseTwistTrajectory(times, twists)
    np.testing.assert_allclose(traj.poses([0.0])[0], np.eye(4), atol=1e-15)
    t = np.array([0.05, 0.2, 0.3, 0.4])
    expected = np.stack([traj.motion(k).poses([tk])[0] for k, tk in zip([0, 1, 2, 2], t)])
    np.testing.assert_allclose(traj.poses(t), expected, atol=1e-12)
    np.testing.assert_allclose(traj.knot_poses[2], se3_exp(twists[0] * 0.1) @ se3_exp(twists[1] * 0.15), atol=1e-12)
    np.testing.assert_allclose(traj.twist_at([0.26]), twists[2:3])


def test_bad_motion_inputs():
    with pytest.raises(ConfigError, match="velocity_mps"):
        ConstantTwistMotion([1.0, 2.0], [0, 0, 0])
    with pytest.raises(ConfigError, match="strictly increasing"):
        PiecewiseTwistTrajectory([0.0, 0.0], np.zeros((1, 6)))
    with pytest.raises(ConfigError, match=r"\(2, 6\)"):
        PiecewiseTwistTrajectory([0.0, 1.0, 2.0], np.zeros((1, 6)))

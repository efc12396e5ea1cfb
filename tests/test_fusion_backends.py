"""Fusion back ends on synthetic drives: exact on noiseless twists, ordered on noisy ones."""

import numpy as np
import pytest

from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.fusion import BACKENDS, FusionConfig, Trajectory, fuse, make_steps, pose_errors, simulate_imu
from radar_odom.fusion.base import interval_bounds
from radar_odom.fusion.imu import ImuMeasurements, ImuNoise
from radar_odom.fusion.synthetic import (
    DEFAULT_RADAR_STD,
    SCENARIO_EXTRINSICS as EXTRINSICS,
    SCENARIO_IMU_RATE_HZ as IMU_RATE_HZ,
    SCENARIO_UPDATES as N_STEPS,
    seeded_drive,
    simulate_estimates,
)

ALL = ["dead-reckoning", "ekf", "gtsam-batch", "gtsam-isam2", "gtsam-imu"]


@pytest.fixture(scope="module")
def drive():
    return seeded_drive()


@pytest.fixture(scope="module")
def noisy_runs(drive):
    truth, times, truth_poses, imu = drive
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(1), extrinsics=EXTRINSICS)
    out = {}
    for name in ALL:
        traj = fuse(est, name, extrinsics=EXTRINSICS, imu=imu if name == "gtsam-imu" else None)
        out[name] = (traj, *pose_errors(traj, truth_poses))
    return out


def _rms(x):
    return float(np.sqrt(np.mean(x**2)))


def test_registry_names():
    from radar_odom.fusion.api import make_backend

    make_backend("dead-reckoning")  # the registry fills on first use
    assert set(ALL) <= set(BACKENDS)


@pytest.mark.parametrize("name", ALL)
def test_noiseless_twists_reproduce_truth(drive, name):
    truth, times, truth_poses, _ = drive
    est = simulate_estimates(truth, times, np.zeros(6), np.random.default_rng(0), extrinsics=EXTRINSICS)
    # noiseless IMU samples (tiny simulated noise), fused with the default noise model
    quiet = ImuNoise(1e-12, 1e-12, 1e-12, 1e-12)
    samples = simulate_imu(truth, IMU_RATE_HZ, 0.0, interval_bounds(times)[-1], np.random.default_rng(0), noise=quiet)
    imu = ImuMeasurements(samples.times_s, samples.accel_mps2, samples.gyro_radps)
    traj = fuse(est, name, extrinsics=EXTRINSICS, imu=imu if name == "gtsam-imu" else None)
    assert len(traj) == N_STEPS + 1
    pos, rot = pose_errors(traj, truth_poses)
    assert pos.max() < 1e-3
    assert rot.max() < 1e-4


def test_fusion_is_no_worse_than_dead_reckoning_and_the_imu_beats_it(noisy_runs):
    # With a motion prior that matches a car the radar-only back ends follow dead reckoning
    # (white twist noise integrates into drift no prior removes); the IMU removes some of it.
    dead = _rms(noisy_runs["dead-reckoning"][1])
    assert _rms(noisy_runs["gtsam-batch"][1]) <= 1.05 * dead
    assert _rms(noisy_runs["ekf"][1]) <= 1.05 * dead
    assert _rms(noisy_runs["gtsam-imu"][1]) < dead


def test_isam2_final_estimate_equals_batch(noisy_runs):
    batch, isam = noisy_runs["gtsam-batch"][0], noisy_runs["gtsam-isam2"][0]
    np.testing.assert_allclose(isam.positions, batch.positions, atol=1e-3)  # 1 mm; iSAM2 relinearises lazily
    std = lambda t: np.sqrt(np.diagonal(t.covariances, axis1=1, axis2=2))  # noqa: E731
    np.testing.assert_allclose(std(isam), std(batch), rtol=1e-2)


def test_radar_imu_beats_radar_alone_in_rotation(noisy_runs):
    assert _rms(noisy_runs["gtsam-imu"][2]) < 0.5 * _rms(noisy_runs["gtsam-batch"][2])


def test_covariances_grow_along_the_drive(noisy_runs):
    for name in ("dead-reckoning", "ekf", "gtsam-batch"):
        cov = noisy_runs[name][0].covariances
        assert cov is not None and cov.shape == (N_STEPS + 1, 6, 6)
        assert np.trace(cov[-1]) > np.trace(cov[1])


@pytest.mark.parametrize("name", ["dead-reckoning", "ekf", "gtsam-batch", "gtsam-imu"])
def test_invalid_estimates_are_bridged(drive, name):
    truth, times, truth_poses, imu = drive
    gaps = list(range(100, 110))
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(3), extrinsics=EXTRINSICS, invalid=gaps)
    traj = fuse(est, name, extrinsics=EXTRINSICS, imu=imu if name == "gtsam-imu" else None)
    assert np.flatnonzero(traj.bridged).tolist() == [k + 1 for k in gaps]
    pos, _ = pose_errors(traj, truth_poses)
    assert pos.max() < 1.0
    if traj.covariances is not None:
        assert np.trace(traj.covariances[111]) > np.trace(traj.covariances[100])


def test_robust_loss_resists_outliers(drive):
    truth, times, truth_poses, _ = drive
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(4), extrinsics=EXTRINSICS,
                             outliers=range(20, 300, 25))
    plain = _rms(pose_errors(fuse(est, "gtsam-batch", extrinsics=EXTRINSICS, robust="none"), truth_poses)[0])
    for loss in ("huber", "cauchy"):
        robust = _rms(pose_errors(fuse(est, "gtsam-batch", extrinsics=EXTRINSICS, robust=loss), truth_poses)[0])
        assert robust < plain


def test_fuse_does_not_modify_inputs(drive):
    truth, times, _, _ = drive
    est = simulate_estimates(truth, times[:20], DEFAULT_RADAR_STD, np.random.default_rng(5))
    before = [e.twist.copy() for e in est]
    ext = EXTRINSICS.copy()
    fuse(est, "gtsam-batch", extrinsics=ext)
    np.testing.assert_array_equal(ext, EXTRINSICS)
    assert all(np.array_equal(a, e.twist) for a, e in zip(before, est))


def test_fuse_errors(drive):
    truth, times, _, imu = drive
    est = simulate_estimates(truth, times[:10], DEFAULT_RADAR_STD, np.random.default_rng(6))
    with pytest.raises(ConfigError, match="unknown fusion back end 'kalman'"):
        fuse(est, "kalman")
    with pytest.raises(ConfigError, match="expected imu=ImuMeasurements"):
        fuse(est, "gtsam-imu")
    with pytest.raises(ConfigError, match="only used by the back ends that need one .*gtsam-imu"):
        fuse(est, "ekf", imu=imu)
    with pytest.raises(ConfigError, match="expected a finite 4 x 4 pose"):
        fuse(est, "ekf", extrinsics=np.eye(3))
    with pytest.raises(DataFormatError, match="strictly increasing"):
        fuse(est[::-1], "ekf")
    all_bad = simulate_estimates(truth, times[:5], DEFAULT_RADAR_STD, np.random.default_rng(6), invalid=range(5))
    with pytest.raises(EstimationError, match="at least one valid estimate, got 0 of 5"):
        make_steps(all_bad)
    with pytest.raises(ConfigError, match="robust"):
        FusionConfig(robust="tukey")


def test_tum_round_trip(tmp_path, noisy_runs):
    traj = noisy_runs["gtsam-batch"][0]
    back = Trajectory.from_tum(traj.to_tum(tmp_path / "batch.tum"))
    np.testing.assert_allclose(back.times_s, traj.times_s, atol=1e-9)
    np.testing.assert_allclose(back.poses, traj.poses, atol=1e-8)
    lines = (tmp_path / "batch.tum").read_text().splitlines()
    assert len(lines[1].split()) == 8


def test_tum_rejects_bad_files(tmp_path):
    path = tmp_path / "bad.tum"
    path.write_text("0 1 2 3\n")
    with pytest.raises(DataFormatError, match="expected 8 columns"):
        Trajectory.from_tum(path)


def test_twist_prior_bounds_what_an_estimate_does_not_observe():
    from radar_odom.fusion.base import apply_twist_prior

    cov = np.diag([1e-6, 1e-6, 1e-6, 1e6, 1e6, 1e6])  # a Doppler-only estimate
    x, post = apply_twist_prior([1.0, 10.0, 0.0, 0.0, 0.0, 0.0], cov, [0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(x[:3], [1.0, 10.0, 0.0], atol=1e-8)  # measured: unchanged
    np.testing.assert_allclose(np.diag(post)[3:], 1.0, rtol=1e-5)  # unobserved: the prior
    np.testing.assert_allclose(np.diag(post)[:3], 1e-6, rtol=1e-5)


def test_doppler_only_estimates_through_a_lever_arm_stay_accurate():
    # Variances from 1e-6 to 1e6 with a 2 m lever arm: the body velocity must still be the
    # radar's, rotated (the prior makes omega 0 and the lever-arm term vanishes).
    from radar_odom.egomotion.base import EgoMotion

    extrinsics = np.eye(4)
    extrinsics[:3, :3] = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # yaw -90 deg
    extrinsics[:3, 3] = [2.0, -0.9, 0.5]
    cov = np.diag([1e-6, 2e-6, 3e-6, 1e6, 1e6, 1e6])
    estimates = [EgoMotion(0.0185 * k, [0.1, 8.0, 0.0], [0.0, 0.0, 0.0], cov, 20, True) for k in range(5)]
    steps = make_steps(estimates, extrinsics, FusionConfig(twist_prior_std=(np.inf, np.inf, np.inf, 1, 1, 1)))
    for step in steps:
        np.testing.assert_allclose(step.twist[:3], extrinsics[:3, :3] @ [0.1, 8.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(step.twist[3:], 0.0, atol=1e-9)

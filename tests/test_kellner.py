"""Kellner's Doppler-profile ego-motion: RANSAC, least squares, planar and 3-D, from frames and clouds."""

import json

import numpy as np
import pytest
from conftest import case_a_frames

from radar_odom import ConstantTwistMotion, RadarConfig, Scatterers, simulate_frame
from radar_odom.cli import main
from radar_odom.egomotion.base import ESTIMATORS, estimate, make_estimator
from radar_odom.egomotion.kellner import (
    UNOBSERVED_VARIANCE,
    KellnerConfig,
    KellnerEstimator,
    RansacConfig,
    ransac_doppler_fit,
)
from radar_odom.egomotion.pointcloud import PointCloud, point_cloud_from_frame
from radar_odom.errors import ConfigError, EstimationError
from radar_odom.io import save_frame
from radar_odom.scene import amplitude_from_rcs, directions

RADAR = RadarConfig()
BIN_MPS = RADAR.velocity_resolution_mps(RADAR.n_chirps)  # 0.38 m/s: the 256-chirp cloud's Doppler bin
TOLERANCE_MPS = 0.1 * BIN_MPS
"""Per-axis velocity tolerance: a tenth of the Doppler bin. The points' radial velocities are
within 0.03 bin (sub-bin interpolation, phase centre); least squares over about 35 points in a
+-30 deg x 0-60 deg field of view amplifies that by a geometric factor of 2-3."""


def _frames(seed, n, **draw):
    return case_a_frames(seed, n, noise_seed_stride=100, **draw)


@pytest.fixture(scope="module")
def static_frames():
    return _frames(3, 3, n_targets=50)


@pytest.fixture(scope="module")
def moving_frames():
    return _frames(4, 3, n_targets=150, moving_fraction=0.3)


def test_registered_names():
    assert {"kellner", "kellner-2d"} <= set(make_estimator("kellner") and ESTIMATORS)
    assert make_estimator("kellner").config.model == "3d"
    assert make_estimator("kellner-2d").config.model == "2d"


def test_static_scene_3d(static_frames):
    est = KellnerEstimator()
    for frame, motion in static_frames:
        r = est.process_frame(frame)
        assert r.valid and r.method == "kellner"
        assert np.all(np.abs(r.velocity_mps - motion.velocity_mps) < TOLERANCE_MPS), (
            r.velocity_mps - motion.velocity_mps
        )
        # Rotation is not observed: 0 with a huge variance, uncorrelated with the velocity.
        np.testing.assert_array_equal(r.angular_velocity_radps, 0.0)
        np.testing.assert_array_equal(np.diag(r.covariance)[3:], UNOBSERVED_VARIANCE)
        np.testing.assert_array_equal(r.covariance[:3, 3:], 0.0)
        assert np.all(np.linalg.eigvalsh(r.covariance[:3, :3]) > 0)
        assert r.time_s == pytest.approx(RADAR.pri_s * (RADAR.n_chirps - 1) / 2)
        assert r.diagnostics["inlier_threshold_mps"] == pytest.approx(0.25 * BIN_MPS)


def test_thirty_percent_moving_targets_keep_the_accuracy(moving_frames):
    est = KellnerEstimator()
    for frame, motion in moving_frames:
        r = est.process_frame(frame)
        assert r.valid
        assert np.all(np.abs(r.velocity_mps - motion.velocity_mps) < TOLERANCE_MPS), (
            r.velocity_mps - motion.velocity_mps
        )
        assert r.diagnostics["inliers"] < r.n_detections  # movers are rejected


def test_planar_model_on_a_planar_scene():
    """Kellner's original model holds for scatterers in the x-y plane and planar motion."""
    rng = np.random.default_rng(9)
    n = 40
    r = rng.uniform(3, 30, n)
    az = np.deg2rad(rng.uniform(-40, 40, n))
    positions = directions(az, np.zeros(n)) * r[:, None]
    motion = ConstantTwistMotion([1.5, 12.0, 0.0], [0.0, 0.0, 0.0])
    frame = simulate_frame(
        Scatterers(positions, amplitude_from_rcs(rng.uniform(-3, 3, n), rng)), motion, RADAR, rng=5
    )
    r2 = make_estimator("kellner-2d").process_frame(frame)
    assert r2.valid and r2.method == "kellner-2d"
    assert np.all(np.abs(r2.velocity_mps[:2] - motion.velocity_mps[:2]) < TOLERANCE_MPS)
    assert r2.velocity_mps[2] == 0.0 and r2.covariance[2, 2] == UNOBSERVED_VARIANCE


def test_ransac_rejects_outliers_and_stops_early():
    rng = np.random.default_rng(0)
    k = 60
    u = directions(rng.uniform(-0.6, 0.6, k), rng.uniform(0, 1.0, k))
    v = np.array([-1.0, 12.0, 2.0])
    sigma = 0.005
    vr = -u @ v + rng.normal(0, sigma, k)
    clean, iterations = ransac_doppler_fit(u, vr, 0.05, np.random.default_rng(1))
    assert iterations == 1  # every point is an inlier: one set reaches the confidence
    moving = rng.permutation(k)[: k * 3 // 10]
    vr_moving = vr.copy()
    vr_moving[moving] += rng.uniform(0.5, 3.0, moving.size)
    fit, iterations = ransac_doppler_fit(u, vr_moving, 0.05, np.random.default_rng(1))
    assert iterations > 1
    assert not np.any(fit.inliers[moving]) and np.count_nonzero(fit.inliers) >= k - moving.size - 2
    # Least squares on the inliers: error within 4 standard deviations of its own covariance.
    std = np.sqrt(np.diag(fit.covariance))
    assert np.all(np.abs(fit.x - v) < 4 * std) and np.all(std < 3 * sigma)
    assert fit.sigma == pytest.approx(sigma, rel=0.3)
    with pytest.raises(EstimationError, match="more than 3 points"):
        ransac_doppler_fit(u[:3], vr[:3], 0.05, rng)


def test_user_point_cloud():
    rng = np.random.default_rng(2)
    k = 30
    az, el = rng.uniform(-0.5, 0.5, k), rng.uniform(0, 0.8, k)
    v = np.array([0.5, 10.0, -1.0])
    vr = -directions(az, el) @ v + rng.normal(0, 0.01, k)
    cloud = PointCloud.from_arrays(rng.uniform(2, 30, k), az, vr, elevation_rad=el, time_s=3.0)
    est = KellnerEstimator()
    with pytest.raises(ConfigError, match="inlier_threshold_mps"):
        est.process_point_cloud(cloud)  # no Doppler bin known, no threshold given
    r = KellnerEstimator(ransac=RansacConfig(inlier_threshold_mps=0.05)).process_point_cloud(cloud)
    assert r.valid and r.time_s == 3.0 and np.all(np.abs(r.velocity_mps - v) < 0.02)
    binned = PointCloud.from_arrays(cloud.range_m, az, vr, el, velocity_resolution_mps=0.4)
    assert est.process_point_cloud(binned).valid
    few = est.process_point_cloud(binned.subset(slice(0, 4)))
    assert not few.valid and "fewer than 6" in few.diagnostics["reason"]


def test_cli_estimate_kellner_json(static_frames, tmp_path, capsys):
    frame, motion = static_frames[0]
    path = tmp_path / "f.h5"
    save_frame(path, frame)
    capsys.readouterr()
    assert main(["estimate", str(path), "--method", "kellner", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["method"] == "kellner" and data["valid"] is True
    assert np.all(np.abs(np.array(data["error"]["velocity_mps"])) < TOLERANCE_MPS)
    assert estimate(frame, "kellner").velocity_mps == pytest.approx(data["velocity_mps"])


def test_the_cloud_of_a_frame_is_what_kellner_fits(static_frames):
    frame, _ = static_frames[1]
    est = KellnerEstimator()
    a, b = est.process_frame(frame), est.process_point_cloud(point_cloud_from_frame(frame))
    np.testing.assert_array_equal(a.velocity_mps, b.velocity_mps)


def test_config_errors():
    with pytest.raises(ConfigError, match="model"):
        KellnerConfig(model="4d")
    with pytest.raises(ConfigError, match="confidence"):
        RansacConfig(confidence=1.0)
    with pytest.raises(ConfigError, match="max_iterations"):
        RansacConfig(max_iterations=0)
    with pytest.raises(ConfigError, match="unexpected keyword"):
        make_estimator("kellner", iterations=10)

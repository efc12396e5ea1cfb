"""NDT scan registration: known displacements, clustering, velocities, the stateful frame API."""

import numpy as np
import pytest

from radar_odom import Frame, RadarConfig, draw_case_a, simulate_frame
from radar_odom.egomotion.base import ESTIMATORS, make_estimator
from radar_odom.egomotion.kellner import UNOBSERVED_VARIANCE
from radar_odom.egomotion.ndt import NdtConfig, NdtEstimator, clustered_points, ndt_components, ndt_register
from radar_odom.egomotion.pointcloud import PointCloud
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.motion import euler_to_rotation, se3_exp

N_CLUSTERS, PER_CLUSTER = 10, 20
SPREAD_M = 0.4
"""Standard deviation of the points about their cluster centre [m]."""
NOISE_M = 0.02
"""Measurement noise of every point, in each scan [m]."""


def _tolerances(n_points: int, lever_m: float) -> tuple[float, float]:
    """Translation [m] and rotation [rad] tolerances of an NDT registration.

    NDT fits each point to its cell's distribution, so the pose is known as well as a mean of
    n samples of the within-cell spread: the points' spread about their cell means (at most
    SPREAD_M, and at most cell / sqrt(12) = 0.58 m for 2 m cells) plus both scans' noise,
    ``sigma_t = sqrt(SPREAD_M^2 + 2 NOISE_M^2) / sqrt(n)``; the rotation is that over the
    points' lever arm about their centroid. Four standard deviations.
    """
    sigma_t = np.sqrt(SPREAD_M**2 + 2 * NOISE_M**2) / np.sqrt(n_points)
    return 4 * sigma_t, 4 * sigma_t / lever_m


def _scene(rng, d=2):
    lo, hi = [2.0, -15.0, 0.0][:d], [30.0, 15.0, 8.0][:d]
    centres = rng.uniform(lo, hi, (N_CLUSTERS, d))
    return np.repeat(centres, PER_CLUSTER, axis=0) + rng.normal(0, SPREAD_M, (N_CLUSTERS * PER_CLUSTER, d))


def _lever(points):
    return float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1))))


@pytest.mark.parametrize("components", ["grid", "clusters"])
def test_recovers_a_known_planar_displacement(components):
    rng = np.random.default_rng(5)
    for _ in range(3):
        ref = _scene(rng)
        t, yaw = np.array([0.4, -0.25]), np.deg2rad(2.0)
        rot = euler_to_rotation(0, 0, yaw)[:2, :2]
        moving = (ref - t) @ rot + rng.normal(0, NOISE_M, ref.shape)  # reference = R moving + t
        reg = ndt_register(ref + rng.normal(0, NOISE_M, ref.shape), moving, NdtConfig(components=components))
        tol_t, tol_r = _tolerances(ref.shape[0], _lever(ref))
        assert np.all(np.abs(reg.parameters[:2] - t) < tol_t), (reg.parameters, tol_t)
        assert abs(reg.parameters[2] - yaw) < tol_r
        np.testing.assert_allclose(reg.pose[:2, :2], rot, atol=tol_r)
        # The covariance is of the right size: not claiming more than the tolerance allows.
        assert np.all(np.sqrt(np.diag(reg.covariance))[:2] < tol_t)
        assert reg.n_matched >= 0.9 * ref.shape[0] and reg.converged


def test_recovers_a_known_3d_displacement():
    rng = np.random.default_rng(6)
    ref = _scene(rng, d=3)
    t = np.array([0.3, -0.2, 0.15])
    rot = euler_to_rotation(0.01, -0.015, 0.03)
    moving = (ref - t) @ rot + rng.normal(0, NOISE_M, ref.shape)
    reg = ndt_register(ref, moving)
    tol_t, tol_r = _tolerances(ref.shape[0], _lever(ref))
    assert np.all(np.abs(reg.parameters[:3] - t) < tol_t)
    assert np.all(np.abs(reg.parameters[3:] - [0.01, -0.015, 0.03]) < tol_r)


def test_dbscan_drops_isolated_points():
    rng = np.random.default_rng(7)
    ref = _scene(rng)
    moving = ref - [0.3, 0.1] + rng.normal(0, NOISE_M, ref.shape)
    lonely = np.column_stack([np.linspace(-40, 40, 20), np.full(20, 60.0)])  # 4.2 m apart, far from all
    labels = clustered_points(np.vstack([moving, lonely]))
    assert np.all(labels[-20:] == -1) and np.all(labels[:-20] >= 0)
    reg = ndt_register(ref, np.vstack([moving, lonely]))
    assert reg.n_moving == moving.shape[0]
    tol_t, _ = _tolerances(ref.shape[0], _lever(ref))
    assert np.all(np.abs(reg.parameters[:2] - [0.3, 0.1]) < tol_t)


def test_components_are_regularised():
    line = np.column_stack([np.linspace(0.1, 1.9, 10), np.full(10, 0.5)])  # collinear, one cell
    means, cov = ndt_components(line, np.zeros(10, dtype=int), NdtConfig(min_std_m=0.05))
    assert means.shape == (1, 2)
    np.testing.assert_allclose(means[0], [1.0, 0.5])
    assert np.linalg.eigvalsh(cov[0])[0] == pytest.approx(0.05**2)
    means, _ = ndt_components(line[:2], None, NdtConfig())  # too few points for a distribution
    assert means.shape == (0, 2)


def _radar_scan(points_world, pose, time_s, rng, range_noise_m=0.02, angle_noise_rad=0.002):
    """A user's point cloud of static points seen from a radar pose (radar to world)."""
    local = (points_world - pose[:3, 3]) @ pose[:3, :3]
    r = np.linalg.norm(local, axis=1) + rng.normal(0, range_noise_m, len(local))
    az = np.arctan2(local[:, 1], local[:, 0]) + rng.normal(0, angle_noise_rad, len(local))
    el = np.arcsin(local[:, 2] / np.linalg.norm(local, axis=1)) + rng.normal(0, angle_noise_rad, len(local))
    return PointCloud.from_arrays(r, az, np.zeros(len(local)), elevation_rad=el, time_s=time_s)


def test_velocity_of_a_static_scene_from_point_clouds():
    """Planar motion between two scans one frame period apart: the velocity is the registered
    displacement over dt, within the registration tolerance over dt (3 m/s here: scan matching
    resolves a 26 cm step to centimetres)."""
    rng = np.random.default_rng(8)
    world = np.column_stack([_scene(rng), rng.uniform(0, 3, N_CLUSTERS * PER_CLUSTER)])
    twist = np.array([1.0, 12.0, 0.0, 0.0, 0.0, 0.2])
    dt = RadarConfig().frame_period_s
    scans = [_radar_scan(world, se3_exp(twist * t), t, rng) for t in (0.0, dt)]
    est = NdtEstimator()
    first = est.process_point_cloud(scans[0])
    assert not first.valid and "no previous point cloud" in first.diagnostics["reason"]
    r = est.process_point_cloud(scans[1])
    assert r.valid and r.method == "ndt" and r.time_s == pytest.approx(dt / 2)
    tol_t, tol_r = _tolerances(world.shape[0], _lever(world[:, :2]))
    assert np.all(np.abs(r.velocity_mps[:2] - twist[:2]) < tol_t / dt), r.velocity_mps
    assert abs(r.angular_velocity_radps[2] - twist[5]) < tol_r / dt
    # Planar: vz, pitch and roll rates are not observed.
    assert r.velocity_mps[2] == 0.0 and np.all(r.angular_velocity_radps[:2] == 0.0)
    np.testing.assert_array_equal(np.diag(r.covariance)[[2, 3, 4]], UNOBSERVED_VARIANCE)
    assert np.all(r.std[[0, 1]] < tol_t / dt)
    again = est.process_point_cloud(scans[1])
    assert not again.valid and "do not increase" in again.diagnostics["reason"]


@pytest.fixture(scope="module")
def two_frames():
    radar = RadarConfig()
    d = draw_case_a(np.random.default_rng(3), 300)
    return [
        simulate_frame(d.scatterers, d.motion, radar, start_time_s=k * radar.frame_period_s, rng=k)
        for k in range(2)
    ]


def test_frame_sequence_api(two_frames):
    """Raw frames: the first is registered within itself (chirp groups) or is invalid; the second
    against the first. The simulator's sparse point clouds (one point per range-Doppler cell)
    seldom give DBSCAN clusters, so only the bookkeeping is checked here."""
    radar = two_frames[0].radar
    results = NdtEstimator().process_sequence(two_frames)
    assert len(results) == 2 and all(r.method == "ndt" for r in results)
    first, second = results
    if first.valid:
        assert first.diagnostics["mode"] == "chirp-groups"
        assert first.diagnostics["dt_s"] == pytest.approx((radar.n_chirps - 64) * radar.pri_s)
    else:
        assert first.diagnostics["reason"]
    if second.valid:
        assert second.diagnostics["dt_s"] == pytest.approx(radar.frame_period_s)
        assert second.time_s == pytest.approx(
            radar.frame_period_s / 2 + radar.pri_s * (radar.n_chirps - 1) / 2
        )
    else:
        assert "NDT" in second.diagnostics["reason"]
    strict = NdtEstimator(single_frame="invalid").process_sequence(two_frames[:1])
    assert not strict[0].valid and strict[0].diagnostics["reason"] == "no previous frame to register against"
    bad = two_frames[0].cube.copy()
    bad[0, 0, 0] = np.nan
    est = NdtEstimator()
    assert not est.process_frame(Frame(bad, radar, two_frames[0].array)).valid


def test_registry_and_errors():
    assert "ndt" in ESTIMATORS and isinstance(make_estimator("ndt"), NdtEstimator)
    with pytest.raises(ConfigError, match="dimensions"):
        NdtConfig(dimensions=4)
    with pytest.raises(ConfigError, match="cell_size_m"):
        NdtConfig(cell_size_m=0)
    with pytest.raises(DataFormatError, match="same dimension"):
        ndt_register(np.zeros((10, 2)), np.zeros((10, 3)))
    with pytest.raises(DataFormatError, match="finite"):
        ndt_register(np.full((10, 2), np.nan), np.zeros((10, 2)))


def test_convergence_is_judged_by_the_projects_own_criterion():
    """An optimiser's success flag changes between releases; the registration's ``converged``
    is the project's stationarity test, so a run cut short is not converged and a finished one is."""
    rng = np.random.default_rng(5)
    ref = _scene(rng)
    t, rot = np.array([0.4, -0.25]), euler_to_rotation(0, 0, np.deg2rad(2.0))[:2, :2]
    moving = (ref - t) @ rot + rng.normal(0, NOISE_M, ref.shape)
    cut = ndt_register(ref, moving, NdtConfig(max_iterations=2, association_passes=1))
    full = ndt_register(ref, moving, NdtConfig(association_passes=1))
    assert not cut.converged and full.converged


def test_stationarity_test_on_a_quadratic():
    from radar_odom.egomotion.ndt import _stationary

    h_inv = np.diag([0.5, 2.0])
    assert _stationary(-10.0, np.array([1e-6, -1e-6]), h_inv)
    assert not _stationary(-10.0, np.array([1e-2, 0.0]), h_inv)
    assert not _stationary(-10.0, np.array([np.nan, 0.0]), h_inv)

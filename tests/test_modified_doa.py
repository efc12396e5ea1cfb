"""Modified DOA: the proposed method's cells and angles, velocity from their Doppler bins."""

import numpy as np
import pytest

from radar_odom import Frame, RadarConfig, draw_case_a, simulate_frame
from radar_odom.egomotion.base import ESTIMATORS, make_estimator
from radar_odom.egomotion.kellner import UNOBSERVED_VARIANCE, KellnerEstimator, RansacConfig
from radar_odom.egomotion.modified_doa import ModifiedDoaConfig, ModifiedDoaEstimator
from radar_odom.egomotion.pointcloud import point_cloud_from_frame
from radar_odom.egomotion.yuan import YuanConfig, YuanEstimator, measure_cells
from radar_odom.errors import ConfigError
from radar_odom.montecarlo import format_table, run_case

RADAR = RadarConfig()
BIN_MPS = RADAR.velocity_resolution_mps(64)  # 1.52 m/s: the Doppler bin of one 64-chirp group
TOLERANCE_MPS = 0.05 * BIN_MPS
"""Per-axis tolerance, a twentieth of a group's Doppler bin (76 mm/s): the cells' Doppler-bin
radial velocities are within about 0.02 bin of -u . v; 20-30 cells in the case-A field of view
amplify that by a geometric factor of 2-3."""


@pytest.fixture(scope="module")
def case_a():
    rng = np.random.default_rng(21)
    out = []
    for k in range(3):
        d = draw_case_a(rng, 50)
        out.append((simulate_frame(d.scatterers, d.motion, RADAR, rng=k), d.motion))
    return out


def test_registered():
    assert "modified-doa" in ESTIMATORS
    assert isinstance(make_estimator("modified-doa"), ModifiedDoaEstimator)


def test_static_scene(case_a):
    est = ModifiedDoaEstimator()
    for frame, motion in case_a:
        r = est.process_frame(frame)
        assert r.valid and r.method == "modified-doa"
        assert np.all(np.abs(r.velocity_mps - motion.velocity_mps) < TOLERANCE_MPS), (
            r.velocity_mps - motion.velocity_mps
        )
        np.testing.assert_array_equal(r.angular_velocity_radps, 0.0)
        np.testing.assert_array_equal(np.diag(r.covariance)[3:], UNOBSERVED_VARIANCE)
        assert r.diagnostics["inlier_threshold_mps"] == pytest.approx(0.25 * BIN_MPS)


def test_same_cells_groups_and_time_as_the_proposed_method(case_a):
    frame, _ = case_a[0]
    mine = ModifiedDoaEstimator().process_frame(frame)
    theirs = YuanEstimator().process_frame(frame)
    cells = measure_cells(frame, YuanConfig().cells, (0, 192), 64)
    assert mine.n_detections == len(cells)
    assert mine.diagnostics["groups"] == theirs.diagnostics["groups"] == (0, 192)
    assert mine.time_s == theirs.time_s
    # The phase differences are what the proposed method adds: it is far more accurate.
    truth = frame.truth.velocity_mps
    assert np.max(np.abs(theirs.velocity_mps - truth)) < np.max(np.abs(mine.velocity_mps - truth))


def test_other_groups_follow_the_proposed_settings(case_a):
    frame, motion = case_a[1]
    est = ModifiedDoaEstimator(proposed=YuanConfig(group_length=128, separation=128))
    r = est.process_frame(frame)
    assert r.valid and r.diagnostics["groups"] == (0, 128)
    assert r.diagnostics["inlier_threshold_mps"] == pytest.approx(0.25 * RADAR.velocity_resolution_mps(128))
    assert np.all(np.abs(r.velocity_mps - motion.velocity_mps) < TOLERANCE_MPS)


def test_point_cloud_is_kellners_3d_fit(case_a):
    frame, _ = case_a[2]
    cloud = point_cloud_from_frame(frame)
    a = ModifiedDoaEstimator().process_point_cloud(cloud)
    b = KellnerEstimator().process_point_cloud(cloud)
    np.testing.assert_array_equal(a.velocity_mps, b.velocity_mps)
    assert a.method == "modified-doa"


def test_noise_only_is_invalid(case_a):
    frame, _ = case_a[0]
    rng = np.random.default_rng(1)
    noise = (rng.standard_normal(frame.cube.shape) + 1j * rng.standard_normal(frame.cube.shape)).astype(
        np.complex64
    )
    r = ModifiedDoaEstimator().process_frame(Frame(noise, frame.radar, frame.array))
    assert not r.valid and "fewer than 6" in r.diagnostics["reason"]


def test_monte_carlo_runs_it_beside_the_proposed_method():
    result = run_case("A", trials=2, seed=0, methods=("yuan", "modified-doa"), workers=1)
    table = format_table(result)
    assert "yuan: mean abs error; variance" in table and "modified-doa: mean abs error; variance" in table
    summary = result.points[0].methods
    assert summary["modified-doa"].n_valid == 2
    assert summary["modified-doa"].axes["vy"].mean_abs < TOLERANCE_MPS


def test_config_errors():
    with pytest.raises(ConfigError, match="YuanConfig"):
        ModifiedDoaConfig(proposed="yuan")
    with pytest.raises(ConfigError, match="unexpected keyword"):
        ModifiedDoaEstimator(group_length=64)
    with pytest.raises(ConfigError, match="either config"):
        ModifiedDoaEstimator(ModifiedDoaConfig(), ransac=RansacConfig())

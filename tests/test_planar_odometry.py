"""Odometry from recorded detections: scan velocities, the multi-radar twist filter, the job, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import SHARED_RADARSCENES
from synthetic_recording import lateral_speed, speed, truth_poses, write_recording, yaw_rate

from radar_odom.cli import main
from radar_odom.datasets import Mounting, RadarScenesDataset, Scan, open_dataset
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.planar_odometry import (
    FilterConfig,
    PlanarTwistFilter,
    ScanVelocity,
    ScanVelocityConfig,
    integrate_planar,
    measurement_matrix,
    run_planar_odometry,
    scan_velocity,
)
from radar_odom.recording_odometry import OdometryJob, run_odometry
from radar_odom.scenes.radarscenes import DEFAULT_MOUNTINGS, static_radial_velocity

MOUNTINGS = {sid: Mounting(sid, m.x_m, m.y_m, m.yaw_rad) for sid, m in DEFAULT_MOUNTINGS.items()}
REAL_SEQUENCE = SHARED_RADARSCENES / "sequence_105"


def _scan(velocity, n=200, noise=0.05, moving=0.0, seed=0, t=0.0, sid=2):
    rng = np.random.default_rng(seed)
    az = rng.uniform(-1.0, 1.0, n)
    vr = -(np.cos(az) * velocity[0] + np.sin(az) * velocity[1]) + rng.normal(0, noise, n)
    mov = rng.random(n) < moving
    vr[mov] = rng.uniform(-10, 10, np.count_nonzero(mov))
    return Scan(t, sid, rng.uniform(2, 50, n), az, vr)


@pytest.mark.parametrize("moving", [0.0, 0.4])
def test_scan_velocity_recovers_the_sensor_velocity(moving):
    v = np.array([14.0, -6.0])
    errors, z = [], []
    for seed in range(20):
        got = scan_velocity(_scan(v, moving=moving, seed=seed), ScanVelocityConfig(model_error_mps=1e-6, azimuth_scale_std=0.0))
        assert got.valid
        e = got.velocity_mps - v
        errors.append(e)
        z.append(e @ np.linalg.solve(got.covariance, e))
    # 0.05 m/s per detection over ~200 static points spread over +-1 rad: a few mm/s per axis.
    assert np.sqrt(np.mean(np.square(errors))) < 0.012
    assert 1.0 < np.mean(z) < 3.5  # chi-square(2): mean 2


def test_scan_velocity_invalid_scans_say_why():
    few = _scan(np.array([10.0, 0.0]), n=4)
    got = scan_velocity(few)
    assert not got.valid and "fewer than" in got.reason and got.covariance[0, 0] >= 1e6
    vr = np.full(50, np.nan)
    nan = Scan(0.0, 2, np.ones(50), np.linspace(-1, 1, 50), vr)
    assert not scan_velocity(nan).valid
    with pytest.raises(DataFormatError, match="expected a Scan"):
        scan_velocity("not a scan")


@pytest.mark.parametrize("heading_deg", [0.0, 25.0, 85.0])
def test_azimuth_scale_term_predicts_the_effect_of_an_azimuth_scale_error(heading_deg):
    """The covariance term of ``azimuth_scale_std`` is the fit's response to a common relative
    error of the azimuths: scaling the scan's azimuths by 1.02 moves the velocity by what the
    term's standard deviation at 2 % says, along the velocity and across it."""
    u = np.array([math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))])
    n = np.array([-u[1], u[0]])
    scan = _scan(15.0 * u, n=300, noise=0.03)
    wide = 2.0  # an inlier threshold that keeps every point in both fits: the term is the linear response
    plain = scan_velocity(scan, ScanVelocityConfig(azimuth_scale_std=0.0, inlier_threshold_mps=wide))
    added = scan_velocity(scan, ScanVelocityConfig(azimuth_scale_std=0.02, inlier_threshold_mps=wide)).covariance - plain.covariance
    scaled = Scan(0.0, 2, scan.range_m, scan.azimuth_rad * 1.02, scan.radial_velocity_mps)
    shift = scan_velocity(scaled, ScanVelocityConfig(azimuth_scale_std=0.0, inlier_threshold_mps=wide)).velocity_mps - plain.velocity_mps
    for d in (u, n):
        predicted = math.sqrt(d @ added @ d)
        if predicted > 0.05:  # the component the error moves (a few cm/s or more)
            assert abs(shift @ d) == pytest.approx(predicted, rel=0.1)
        else:
            assert abs(shift @ d) < 0.05
    # A radar whose velocity lies 25 deg off its boresight (RadarScenes' front radars) has the
    # error across the velocity, the side radars (85 deg) along it.
    across = math.sqrt(n @ added @ n)
    if heading_deg == 25.0:
        assert across > 0.08
    if heading_deg == 85.0:
        assert across < 0.04


def test_measurement_matrix_is_the_static_doppler_model():
    rng = np.random.default_rng(1)
    for sid, m in MOUNTINGS.items():
        twist = np.array([17.0, 0.3, 0.12])
        vs = measurement_matrix(m) @ twist
        az = rng.uniform(-1, 1, 10)
        expected = static_radial_velocity(az, m.x_m, m.y_m, m.yaw_rad, twist[0], twist[2], twist[1])
        np.testing.assert_allclose(-(np.cos(az) * vs[0] + np.sin(az) * vs[1]), expected, atol=1e-12)


@pytest.mark.parametrize("registrations", [False, True])
def test_filter_jacobian_matches_numeric(registrations):
    filt = PlanarTwistFilter(MOUNTINGS, registrations=registrations)
    x = np.array([[16.0], [0.04], [0.11], [0.004], [0.002], [-0.001], [0.003], [0.0005]])  # + 4 mounting yaws
    if registrations:
        x = np.vstack([x, [[0.007]]])  # the Doppler's yaw-rate error
    x = np.vstack([x, [[0.05]]])  # the yaw acceleration
    n = x.shape[0]
    assert filt._ekf.x.shape[0] == n
    for sid in MOUNTINGS:
        analytic = filt._jacobian(x, sid)
        numeric = np.zeros((2, n))
        for i in range(n):
            d = np.zeros((n, 1))
            d[i] = 1e-6
            numeric[:, i] = ((filt._h(x + d, sid) - filt._h(x - d, sid)) / 2e-6)[:, 0]
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-8)


def test_integrate_planar_closes_a_circle():
    w = 0.2
    pose = np.zeros(3)
    for _ in range(100):
        pose = integrate_planar(pose, np.array([5.0, 0.0, w]), 2 * math.pi / w / 100)
    np.testing.assert_allclose(pose[:2], 0.0, atol=1e-9)
    assert pose[2] == pytest.approx(2 * math.pi)
    straight = integrate_planar(np.array([1.0, 2.0, math.pi / 2]), np.array([3.0, 1.0, 0.0]), 2.0)
    np.testing.assert_allclose(straight, [1.0 - 2.0, 2.0 + 6.0, math.pi / 2], atol=1e-12)


def _synthetic_scans(tmp_path, **kwargs):
    seq = write_recording(tmp_path, **kwargs)
    return RadarScenesDataset(seq)


def test_multi_radar_filter_tracks_a_known_drive(tmp_path):
    ds = _synthetic_scans(tmp_path, duration_s=20.0, moving_share=0.25)
    recs = list(run_planar_odometry(ds.scans(), ds.mountings, registration=None))  # no static world to register
    t = np.array([r.update.time_s for r in recs])
    tw = np.array([r.update.twist for r in recs])
    late = t > 2.0
    e_v = tw[late, 0] - speed(t[late])
    e_w = tw[late, 2] - yaw_rate(t[late])
    assert np.sqrt(np.mean(e_v**2)) < 0.03
    assert np.sqrt(np.mean(e_w**2)) < 0.004
    assert np.sqrt(np.mean((tw[late, 1] - lateral_speed(t[late])) ** 2)) < 0.02  # the slip, up to 0.1 m/s
    assert np.mean([r.update.accepted for r in recs]) > 0.97
    truth = truth_poses(t)
    rel = truth[-1] - truth[0]
    pose = recs[-1].pose - recs[0].pose
    distance = float(np.sum(np.hypot(*np.diff(truth[:, :2], axis=0).T)))
    # The yaw rate's error (about 0.0025 rad/s, correlated over ~0.3 s) averages to ~0.0005 rad/s
    # over the 18 s, a heading error of ~0.009 rad at the end and ~1.4 m across the ~300 m (one
    # standard deviation): 3 m is about two (measured 1.59 m).
    assert np.hypot(*(pose[:2] - rel[:2])) < 0.01 * distance


@pytest.mark.parametrize("world_points", [0, 1500])
def test_filter_is_causal_and_rejects_an_outlier_scan(tmp_path, world_points):
    """With a static world the registrations are active too (``world_points``)."""
    ds = _synthetic_scans(tmp_path, duration_s=6.0, world_points=world_points)
    scans = list(ds.scans())
    base = list(run_planar_odometry(scans, ds.mountings))
    if world_points:
        assert sum(r.update.registration_accepted for r in base) > len(base) // 4
    k = len(scans) // 2
    bad = scans[k]
    corrupt = Scan(bad.time_s, bad.sensor_id, bad.range_m, bad.azimuth_rad, bad.radial_velocity_mps + 3.0 * np.cos(bad.azimuth_rad))
    changed = list(run_planar_odometry(scans[:k] + [corrupt] + scans[k + 1 :], ds.mountings))
    for a, b in zip(base[:k], changed[:k]):  # nothing before the changed scan moves
        np.testing.assert_array_equal(a.update.twist, b.update.twist)
    assert base[k].update.accepted and not changed[k].update.accepted
    assert changed[k].update.nis > 100
    np.testing.assert_allclose(changed[-1].update.twist, base[-1].update.twist, atol=0.02)


def test_filter_errors_name_the_problem():
    filt = PlanarTwistFilter(MOUNTINGS)
    ok = ScanVelocity(1.0, 2, np.array([10.0, 0.0]), np.eye(2) * 1e-3, 50, 60, True)
    filt.update(ok)
    with pytest.raises(DataFormatError, match="time order"):
        filt.update(ScanVelocity(0.5, 2, np.array([10.0, 0.0]), np.eye(2) * 1e-3, 50, 60, True))
    with pytest.raises(DataFormatError, match="no mounting for sensor 9"):
        filt.update(ScanVelocity(2.0, 9, np.array([10.0, 0.0]), np.eye(2) * 1e-3, 50, 60, True))
    with pytest.raises(ConfigError, match="at least one mounting"):
        PlanarTwistFilter({})
    with pytest.raises(ConfigError, match="speed_noise"):
        FilterConfig(speed_noise=0.0)
    with pytest.raises(ConfigError, match="inlier_threshold_mps"):
        ScanVelocityConfig(inlier_threshold_mps=-1.0)


def test_datasets_stream_scans_in_order_with_flat_blocks(tmp_path):
    seq = write_recording(tmp_path, duration_s=3.0)
    ds = open_dataset(seq)
    assert isinstance(ds, RadarScenesDataset) and set(ds.mountings) == {1, 2, 3, 4}
    scans = list(ds.scans())
    assert len(scans) == len(ds) and all(b.time_s >= a.time_s for a, b in zip(scans, scans[1:]))
    one = list(RadarScenesDataset(seq, block_frames=1).scans())
    for a, b in zip(scans, one):
        np.testing.assert_array_equal(a.radial_velocity_mps, b.radial_velocity_mps)
    part = list(ds.scans(1.0, 2.0))
    assert part and all(1.0 <= s.time_s < 2.0 for s in part)
    with pytest.raises(ConfigError, match="stop_s > start_s"):
        list(ds.scans(2.0, 1.0))
    with pytest.raises(DataFormatError, match="no such file"):
        open_dataset(tmp_path / "missing")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.bag").write_text("")
    with pytest.raises(DataFormatError, match="RadarScenes sequence folder"):
        open_dataset(tmp_path / "other")


def test_odometry_job_writes_a_run_and_finds_the_reference_lag(tmp_path):
    (tmp_path / "data").mkdir()
    # placed in the world away from the origin and turned, so that the start pose and the
    # covariance's rotation into the world frame matter
    seq = write_recording(tmp_path / "data", duration_s=20.0, reference_lag_s=0.1, initial_pose=(500.0, -200.0, 2.0))
    out = tmp_path / "run"
    res = run_odometry(open_dataset(seq), out, OdometryJob(), figures=False)
    for name in ("trajectory.tum", "trajectory.cov", "estimates.jsonl", "ground_truth.tum", "results.json", "settings.json"):
        assert (out / name).is_file(), name
    assert res["evaluation_time_offset_s"] == pytest.approx(0.1, abs=0.011)
    m = res["metrics"]
    assert m["yaw_rate_rmse_radps"] < 0.005 and m["forward_speed_rmse_mps"] < 0.04
    assert m["drift_percent"] < 0.3  # measured 0.06 %
    assert m["ape_m"] < 0.5
    # No real-world errors here, so the stated systematic terms make the pose's covariance
    # conservative; it must never be overconfident.
    assert m["pose_nees_mean"] < 6.0
    assert res["metrics_at_zero_offset"]["forward_speed_rmse_mps"] > m["forward_speed_rmse_mps"]
    lines = (out / "estimates.jsonl").read_text().splitlines()
    assert len(lines) == res["scans"] and json.loads(lines[0])["sensor_id"] in (1, 2, 3, 4)
    tum = np.loadtxt(out / "trajectory.tum")
    cov = np.loadtxt(out / "trajectory.cov")
    assert tum.shape == (res["scans"], 8) and cov.shape == (res["scans"], 37)
    full = cov[:, 1:].reshape(-1, 6, 6)
    assert np.all(np.linalg.eigvalsh(full[1:]) > -1e-9)  # each pose covariance is positive semi-definite
    position = full[:, 0, 0] + full[:, 1, 1]
    assert position[-1] > 10 * position[len(position) // 10]  # dead reckoning: it grows with the drive
    with pytest.raises(ConfigError, match="not empty"):
        run_odometry(open_dataset(seq), out, OdometryJob(), figures=False)
    again = run_odometry(open_dataset(seq), out, OdometryJob(duration_s=5.0), overwrite=True, figures=False)
    assert again["scans"] < res["scans"] and len((out / "estimates.jsonl").read_text().splitlines()) == again["scans"]


def test_odometry_cli(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    seq = write_recording(tmp_path / "data", duration_s=4.0)
    assert main(["odometry", str(seq), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "scans over" in text and "drift" in text and "trajectory.png" in text
    assert (tmp_path / "run" / "trajectory.png").is_file()
    assert json.loads((tmp_path / "run" / "settings.json").read_text())["registration"]["max_azimuth_sweep_rad"] > 0
    assert main(["odometry", str(seq), "--out", str(tmp_path / "alone"), "--quiet", "--no-registration", "--no-figures"]) == 0
    assert "registrations" not in capsys.readouterr().out
    alone = json.loads((tmp_path / "alone" / "results.json").read_text())
    assert alone["registrations_accepted"] == 0 and alone["calibration"]["doppler_yaw_rate_error_radps"] is None
    assert json.loads((tmp_path / "alone" / "settings.json").read_text())["registration"] is None
    assert main(["odometry", str(tmp_path / "nothing"), "--out", str(tmp_path / "run2"), "--quiet"]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.skipif(not REAL_SEQUENCE.is_dir(), reason="RadarScenes sequence_105 not present")
def test_real_sequence_odometry_span(tmp_path):
    """20 s of the real drive (gentle curves): bounds about twice the values measured at the
    time of writing (0.023 m/s, 0.0105 rad/s, offset -0.150 s), so a regression shows."""
    res = run_odometry(open_dataset(REAL_SEQUENCE), tmp_path / "run", OdometryJob(start_s=60.0, duration_s=20.0), figures=False)
    m = res["metrics"]
    assert res["scans_accepted"] > 0.97 * res["scans"]
    assert -0.2 < res["evaluation_time_offset_s"] < 0.0
    assert m["forward_speed_rmse_mps"] < 0.05
    assert m["yaw_rate_rmse_radps"] < 0.02


def _bag_inputs(tmp_path):
    (tmp_path / "data").mkdir()
    seq = write_recording(tmp_path / "data", duration_s=6.0)
    ds = open_dataset(seq)
    topics = {sid: f"/radar_{sid}/points" for sid in ds.mountings}
    mount_file = tmp_path / "mountings.json"
    mount_file.write_text(json.dumps({topics[sid]: {"x": m.x_m, "y": m.y_m, "yaw": m.yaw_rad} for sid, m in ds.mountings.items()}))
    return ds, topics, mount_file


@pytest.mark.parametrize("ros1", [False, True])
def test_a_bag_gives_the_estimates_of_the_direct_path(tmp_path, ros1):
    from synthetic_recording import write_bag

    ds, topics, mount_file = _bag_inputs(tmp_path)
    scans = list(ds.scans())
    bag = write_bag(tmp_path / ("drive.bag" if ros1 else "drive"), scans, topics, ros1=ros1)
    from_bag = open_dataset(bag, mount_file, velocity_field="doppler")
    assert {m.sensor_id: (m.x_m, m.y_m) for m in from_bag.mountings.values()} == {
        sid: (m.x_m, m.y_m) for sid, m in ds.mountings.items()
    }
    direct = list(run_planar_odometry(scans, ds.mountings))
    bagged = list(run_planar_odometry(from_bag.scans(), from_bag.mountings))
    assert len(bagged) == len(direct)
    for a, b in zip(direct, bagged):
        assert b.update.time_s == pytest.approx(a.update.time_s, abs=1e-6)
        # float32 points in the bag: the same scans to ~1e-6 m/s, the same RANSAC inliers
        np.testing.assert_allclose(b.update.twist, a.update.twist, atol=1e-4)
    np.testing.assert_allclose(bagged[-1].pose, direct[-1].pose, atol=1e-3)


def test_malformed_bags_get_clear_errors(tmp_path):
    from synthetic_recording import write_bag

    ds, topics, mount_file = _bag_inputs(tmp_path)
    scans = list(ds.scans())[:20]
    bag = write_bag(tmp_path / "ok", scans, topics)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"/no_such_topic": {"x": 1, "y": 0, "yaw": 0}}))
    with pytest.raises(DataFormatError, match="no topic '/no_such_topic'; the bag has"):
        open_dataset(bag, wrong)
    with pytest.raises(DataFormatError, match="no point field 'v_r'; the points have"):
        list(open_dataset(bag, mount_file, velocity_field="v_r").scans())
    no_doppler = write_bag(tmp_path / "nodoppler", scans, topics, drop_field="doppler")
    with pytest.raises(DataFormatError, match="no point field 'doppler'"):
        list(open_dataset(no_doppler, mount_file).scans())
    unsorted = write_bag(tmp_path / "unsorted", scans, topics, swap_first_two=True)
    with pytest.raises(DataFormatError, match="must not go backwards"):
        list(open_dataset(unsorted, mount_file).scans())
    with pytest.raises(ConfigError, match="needs a mountings file"):
        open_dataset(bag)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({topics[1]: {"x": 1}}))
    with pytest.raises(DataFormatError, match="needs x, y and yaw"):
        open_dataset(bag, bad)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "metadata.yaml").write_text("not: a bag\n")
    with pytest.raises(DataFormatError, match="not a readable ROS bag"):
        open_dataset(tmp_path / "broken", mount_file)


def test_odometry_cli_on_a_bag(tmp_path, capsys):
    from synthetic_recording import write_bag

    ds, topics, mount_file = _bag_inputs(tmp_path)
    bag = write_bag(tmp_path / "drive", list(ds.scans()), topics)
    out = tmp_path / "run"
    assert main(["odometry", str(bag), "--mountings", str(mount_file), "--out", str(out), "--quiet", "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "scans over" in text and "drift" not in text  # a bag has no reference: no metrics
    assert not (out / "ground_truth.tum").exists() and "metrics" not in json.loads((out / "results.json").read_text())
    assert main(["odometry", str(bag), "--out", str(tmp_path / "r2"), "--quiet"]) == 2
    assert "needs a mountings file" in capsys.readouterr().err
    seq = tmp_path / "data" / "sequence_1"
    assert main(["odometry", str(seq), "--velocity-field", "v", "--out", str(tmp_path / "r3"), "--quiet"]) == 2
    assert "apply to bags only" in capsys.readouterr().err


@pytest.mark.parametrize("world_points", [0, 1500])
def test_pose_covariance_does_not_shrink_with_scans_that_add_nothing(tmp_path, world_points):
    """Invalid scans between the valid ones leave the trajectory as it is; they must not make
    the pose more certain (the twist's error is correlated over time, not new at every scan).
    With a static world the registrations run through the invalid scans."""
    ds = _synthetic_scans(tmp_path, duration_s=8.0, world_points=world_points)
    scans = list(ds.scans())
    padded = []
    for a, b in zip(scans, scans[1:] + [None]):
        padded.append(a)
        if b is not None:
            for j in (1, 2, 3):
                t = a.time_s + j * (b.time_s - a.time_s) / 4
                padded.append(Scan(t, a.sensor_id, np.ones(2), np.zeros(2), np.zeros(2)))  # 2 detections: invalid
    base = list(run_planar_odometry(scans, ds.mountings))[-1]
    more = list(run_planar_odometry(padded, ds.mountings))[-1]
    np.testing.assert_allclose(more.pose, base.pose, atol=0.05)
    assert np.trace(more.pose_covariance[:2, :2]) > 0.8 * np.trace(base.pose_covariance[:2, :2])
    assert more.pose_covariance[2, 2] > 0.8 * base.pose_covariance[2, 2]


def test_a_scan_fit_does_not_depend_on_the_span(tmp_path):
    ds = _synthetic_scans(tmp_path, duration_s=4.0)
    full = {(s.time_s, s.sensor_id): scan_velocity(s).velocity_mps for s in ds.scans()}
    for s in ds.scans(2.0, 3.0):
        np.testing.assert_array_equal(scan_velocity(s).velocity_mps, full[(s.time_s, s.sensor_id)])


def test_a_span_without_reference_writes_its_trajectory_and_says_why_no_metrics(tmp_path):
    seq = write_recording(tmp_path, duration_s=3.0)
    res = run_odometry(open_dataset(seq), tmp_path / "run", OdometryJob(start_s=1.0, duration_s=0.01), figures=False)
    assert res["scans"] == 1 and res["metrics"] is None and "need 3" in res["metrics_reason"]
    assert (tmp_path / "run" / "trajectory.tum").is_file()
    with pytest.raises(ConfigError, match="scans run from"):
        run_odometry(open_dataset(seq), tmp_path / "run2", OdometryJob(start_s=50.0), figures=False)


def test_the_pose_covariance_turns_with_the_world_start(tmp_path):
    """The same drive (the same detections) placed in the world turned by 2 rad: the written
    trajectory and its covariance are the first run's turned by 2 rad."""
    runs = []
    for k, yaw0 in enumerate((0.0, 2.0)):
        (tmp_path / f"d{k}").mkdir()
        seq = write_recording(tmp_path / f"d{k}", duration_s=5.0, initial_pose=(10.0, 20.0, yaw0))
        run_odometry(open_dataset(seq), tmp_path / f"r{k}", OdometryJob(), figures=False)
        runs.append((np.loadtxt(tmp_path / f"r{k}" / "trajectory.tum"), np.loadtxt(tmp_path / f"r{k}" / "trajectory.cov")))
    c, s = math.cos(2.0), math.sin(2.0)
    turn = np.array([[c, -s], [s, c]])
    (tum0, cov0), (tum1, cov1) = runs
    np.testing.assert_allclose((tum1[:, 1:3] - [10, 20]), (tum0[:, 1:3] - [10, 20]) @ turn.T, atol=1e-6)
    xy0 = cov0[:, 1:].reshape(-1, 6, 6)[:, :2, :2]
    xy1 = cov1[:, 1:].reshape(-1, 6, 6)[:, :2, :2]
    np.testing.assert_allclose(xy1, turn @ xy0 @ turn.T, rtol=1e-5, atol=1e-9 * np.max(xy0))
    assert np.max(np.abs(xy0[-1, 0, 1])) > 1e-3 * np.trace(xy0[-1])  # a non-trivial test: correlated x, y


def test_relative_mounting_yaws_are_learned_from_the_radars_agreement(tmp_path):
    """Radars mounted 2, -1, 0 and 1 mrad off their stated yaws: the filter finds each one's
    error relative to their mean (1.5, -1.5, -0.5, 0.5 mrad); the mean itself stays unobserved."""
    injected = {1: 0.002, 2: -0.001, 3: 0.0, 4: 0.001}
    seq = write_recording(tmp_path, duration_s=20.0, mounting_yaw_errors_rad=injected, noise_mps=0.03)
    ds = open_dataset(seq)
    filt = PlanarTwistFilter(ds.mountings)
    for _ in run_planar_odometry(ds.scans(), ds.mountings, twist_filter=filt, registration=None):
        pass
    mean = np.mean(list(injected.values()))
    for sid, (est, sd) in filt.mounting_yaw_errors.items():
        assert est == pytest.approx(injected[sid] - mean, abs=max(3 * sd, 2e-4)), sid
        assert sd < 5e-4
    assert sum(e for e, _ in filt.mounting_yaw_errors.values()) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("ros1", [False, True])
def test_a_bag_with_a_reference_topic_gets_metrics(tmp_path, ros1):
    from synthetic_recording import write_bag

    ds, topics, mount_file = _bag_inputs(tmp_path)
    bag = write_bag(tmp_path / ("drive.bag" if ros1 else "drive"), list(ds.scans()), topics, ros1=ros1, reference_topic="/odom")
    direct = run_odometry(ds, tmp_path / "direct", OdometryJob(), figures=False)["metrics"]
    bagged = run_odometry(open_dataset(bag, mount_file, reference_topic="/odom"), tmp_path / "bag", OdometryJob(), figures=False)
    m = bagged["metrics"]
    assert "nav_msgs/Odometry" in bagged["reference"]
    for key in ("yaw_rate_rmse_radps", "forward_speed_rmse_mps", "ape_m", "rpe_1s_m"):
        assert m[key] == pytest.approx(direct[key], rel=1e-3), key  # the same reference, read from the bag
    with pytest.raises(DataFormatError, match="no reference topic '/gps'"):
        open_dataset(bag, mount_file, reference_topic="/gps")
    with pytest.raises(DataFormatError, match="expected nav_msgs/Odometry"):
        open_dataset(bag, mount_file, reference_topic=topics[1])


def test_a_tum_reference_replaces_the_recordings_own(tmp_path, capsys):
    """The recording's reference written as a TUM file and read back (speed and yaw rate from
    the poses' differences) gives the same trajectory metrics."""
    from radar_odom.datasets import read_tum_reference

    seq = write_recording(tmp_path, duration_s=8.0)
    ds = open_dataset(seq)
    truth = ds.ground_truth()
    tum = tmp_path / "reference.tum"
    yaw = np.arctan2(truth.poses[:, 1, 0], truth.poses[:, 0, 0])
    np.savetxt(tum, np.column_stack([truth.times_s, truth.poses[:, 0, 3], truth.poses[:, 1, 3], np.zeros_like(yaw),
                                     np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)]))
    ref = read_tum_reference(tum)
    np.testing.assert_allclose(ref.forward_speed_mps[1:-1], truth.forward_speed_mps[1:-1], atol=0.01)
    np.testing.assert_allclose(ref.yaw_rate_radps[1:-1], truth.yaw_rate_radps[1:-1], atol=1e-3)
    own = run_odometry(ds, tmp_path / "own", OdometryJob(), figures=False)["metrics"]
    other = run_odometry(ds, tmp_path / "tum", OdometryJob(), figures=False, reference=ref)
    assert other["reference"] == "reference.tum (TUM)"
    for key in ("ape_m", "rpe_1s_m", "yaw_rate_rmse_radps"):
        assert other["metrics"][key] == pytest.approx(own[key], rel=0.01), key
    assert main(["odometry", str(seq), "--reference", str(tum), "--out", str(tmp_path / "cli"), "--quiet", "--no-figures"]) == 0
    assert "reference.tum (TUM)" in capsys.readouterr().out
    bad = tmp_path / "bad.tum"
    bad.write_text("1 0 0 0 0 0 0 1\n")
    with pytest.raises(DataFormatError, match="at least 3 poses"):
        read_tum_reference(bad)


def test_the_trajectory_starts_on_the_reference_where_the_reference_starts(tmp_path):
    """A reference whose clock leads the radars' by 0.1 s (as RadarScenes' does by 0.125 s)
    covers the first scans only from 0.1 s on: the trajectory is anchored on the reference's
    pose at the first scan it covers, not at a pose clamped to the reference's start."""
    seq = write_recording(tmp_path, duration_s=10.0, reference_lag_s=-0.1)
    res = run_odometry(open_dataset(seq), tmp_path / "run", OdometryJob(), figures=False)
    assert res["evaluation_time_offset_s"] == pytest.approx(-0.1, abs=0.02)
    tum = np.loadtxt(tmp_path / "run" / "trajectory.tum")
    ref = np.loadtxt(tmp_path / "run" / "ground_truth.tum")
    first = int(np.searchsorted(tum[:, 0], ref[0, 0]))
    np.testing.assert_allclose(tum[first, 1:3], ref[0, 1:3], atol=1e-6)
    assert res["metrics"]["ape_m"] < 0.2  # 1.5 m (0.1 s at 15 m/s) with the start clamped

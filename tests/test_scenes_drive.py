"""The virtual side radar along a drive: scatterers, per-frame truth, lazy frames, physics of a frame."""

from __future__ import annotations

import itertools
import types

import numpy as np
import pytest
from conftest import SHARED_RADARSCENES
from scipy.ndimage import maximum_filter

from radar_odom import SimulationConfig
from radar_odom.dsp.range_doppler import range_doppler_spectra, signed_doppler_bins
from radar_odom.errors import ConfigError
from radar_odom.motion import se3_log
from radar_odom.scenes import (
    Drive,
    DriveConfig,
    ScattererConfig,
    VirtualMounting,
    builtin_scene_path,
    open_sequence,
    radar_twist_from_car,
)
from radar_odom.scenes import drive as drive_module

REAL_SEQUENCE = SHARED_RADARSCENES / "sequence_105"


@pytest.fixture(scope="module")
def scene1(tmp_path_factory):
    return open_sequence(builtin_scene_path("scene1", tmp_path_factory.mktemp("cache")))


@pytest.fixture
def small_config(small_radar) -> DriveConfig:
    """64 x 128 frames, no noise, few scatterers: cheap and exact."""
    return DriveConfig(radar=small_radar, max_scatterers=8, simulation=SimulationConfig(snr_db=None))


@pytest.fixture(scope="module")
def drive1(scene1) -> Drive:
    return Drive.from_sequence(scene1)


def test_radar_twist_through_the_lever_arm():
    # Right side, boresight -y of the car: v_radar = (-w x_m, vx - w y_m, 0), omega = (0, 0, w).
    np.testing.assert_allclose(radar_twist_from_car(10.0, 0.2), [-0.4, 10.18, 0, 0, 0, 0.2])
    # Left side, looking left: boresight +y, radar y = car -x.
    np.testing.assert_allclose(
        radar_twist_from_car(10.0, 0.2, VirtualMounting.left()), [0.4, -10.0 + 0.18, 0, 0, 0, 0.2], atol=1e-12
    )


def test_frame_truth_is_the_derivative_of_the_radar_trajectory(drive1):
    cfg = drive1.config
    for k in (0, 200, 777, len(drive1) - 1):
        truth = drive1.truth(k)
        t_mid = drive1.mid_time_s(k)
        # Body twist from the radar's ground-truth poses: T(t)^-1 T(t + h) = exp(h xi).
        h = 1e-4
        a, b = drive1.radar_trajectory.poses([t_mid - h / 2, t_mid + h / 2])
        numeric = se3_log(np.linalg.inv(a) @ b) / h
        np.testing.assert_allclose(
            numeric, np.concatenate([truth.velocity_mps, truth.angular_velocity_radps]), atol=2e-3
        )
        # ... and the lever-arm formula from the car's odometry twist.
        car = drive1.car.twists([t_mid])[0]
        np.testing.assert_allclose(
            np.concatenate([truth.velocity_mps, truth.angular_velocity_radps]),
            radar_twist_from_car(car[0], car[5], cfg.mounting, vy_mps=car[1]),
            atol=1e-12,
        )
        assert (
            truth.velocity_mps[2] == 0
            and truth.angular_velocity_radps[0] == truth.angular_velocity_radps[1] == 0
        )
        # The radar moves mostly along its own y (the car's forward direction).
        assert truth.velocity_mps[1] > 4.0


def test_the_simulated_car_slips_outwards_in_turns(scene1, drive1):
    recorded = scene1.car_trajectory()
    compliance = drive1.config.side_slip_rad_per_mps2
    assert compliance > 0 and np.all(recorded.vy_mps == 0)  # odometry has no lateral velocity
    car = drive1.car
    np.testing.assert_allclose(car.vy_mps, -compliance * recorded.vx_mps**2 * recorded.yaw_rate_radps, atol=1e-15)
    np.testing.assert_array_equal(car.yaw_rad, recorded.yaw_rad)
    assert np.abs(car.vy_mps).max() > 0.05  # scene1's left turn: about 2.3 m/s^2
    # The positions are the integral of the slipping twist: the poses' derivative is (vx, vy, wz).
    k = int(np.argmax(np.abs(car.vy_mps)))
    t = (car.times_s[k] + car.times_s[k + 1]) / 2
    h = 1e-4
    a, b = car.poses([t - h / 2, t + h / 2])
    np.testing.assert_allclose(se3_log(np.linalg.inv(a) @ b) / h, car.twists([t])[0], atol=1e-6)
    assert recorded.with_side_slip(0.0) is recorded
    with pytest.raises(ConfigError, match="expected a finite compliance, got nan"):
        recorded.with_side_slip(float("nan"))
    with pytest.raises(ConfigError, match="DriveConfig.side_slip_rad_per_mps2 must be a finite number"):
        DriveConfig(side_slip_rad_per_mps2=float("inf"))


def test_frame_motion_starts_on_the_trajectory(drive1):
    k = 321
    motion = drive1.motion(k)
    t0 = drive1.frame_times_s[k]
    np.testing.assert_allclose(motion.poses([t0])[0], drive1.radar_trajectory.poses([t0])[0], atol=1e-12)
    # Radar pose = car pose times the mounting; height 0.5 m, boresight to the car's right.
    car = drive1.car.poses([t0])[0]
    np.testing.assert_allclose(motion.pose0, car @ drive1.config.mounting.pose, atol=1e-9)
    assert motion.pose0[2, 3] == pytest.approx(0.5)
    np.testing.assert_allclose(motion.pose0[:3, 0], -car[:3, 1], atol=1e-12)


def test_ground_truth_accessor(drive1):
    gt = drive1.ground_truth()
    n = len(drive1)
    assert gt.radar_poses.shape == (n, 4, 4) and gt.car_poses.shape == (n, 4, 4)
    assert gt.radar_twists.shape == (n, 6) and gt.car_twists.shape == (n, 6)
    np.testing.assert_allclose(np.diff(gt.times_s), 18.5e-3)
    assert gt.times_s[-1] + 256 * 20e-6 <= drive1.sequence.stop_s + 1e-9
    np.testing.assert_allclose(
        gt.radar_twists[100],
        np.concatenate([drive1.truth(100).velocity_mps, drive1.truth(100).angular_velocity_radps]),
    )
    np.testing.assert_allclose(gt.radar_poses, gt.car_poses @ drive1.config.mounting.pose, atol=1e-9)
    # The car's forward speed is the odometry's.
    assert 5.0 <= gt.car_twists[:, 0].min() and gt.car_twists[:, 0].max() <= 15.0
    assert n >= 300


def test_scatterers_in_view_and_strongest(scene1):
    config = DriveConfig(max_scatterers=60)
    drive = Drive.from_sequence(scene1, config)
    unlimited = Drive.from_sequence(scene1, DriveConfig(max_scatterers=100_000))
    for k in (50, 400, 900):
        scat = drive.frame_scatterers(k)
        assert 0 < len(scat) <= 60
        t_mid = drive.mid_time_s(k)
        assert scat.reference_time_s == pytest.approx(t_mid)
        pose = drive.motion(k).poses([t_mid])[0]
        local = (scat.positions_m - pose[:3, 3]) @ pose[:3, :3]
        r = np.linalg.norm(local, axis=1)
        assert np.all((r >= 1.0) & (r <= 40.0))
        assert np.all(np.abs(np.arctan2(local[:, 1], local[:, 0])) <= np.deg2rad(60))
        assert np.all(np.abs(np.arcsin(local[:, 2] / r)) <= np.deg2rad(60))
        np.testing.assert_allclose(scat.positions_m[:, 2], 3.0)  # the paper's fixed height
        everything = unlimited.frame_scatterers(k)
        assert len(everything) >= len(scat)
        if len(everything) > 60:  # the cap keeps the strongest
            assert np.abs(scat.amplitudes).min() >= np.sort(np.abs(everything.amplitudes))[-60] - 1e-9


def test_moving_objects_policy(scene1):
    moving = Drive.from_sequence(scene1, DriveConfig(max_scatterers=100_000))
    dropped = Drive.from_sequence(scene1, DriveConfig(scatterers=ScattererConfig(moving="drop")))
    assert dropped.scatterers.n_moving == 0
    assert moving.scatterers.n_moving > 1000
    assert moving.scatterers.n_static == dropped.scatterers.n_static
    counts = [int(np.count_nonzero(moving.frame_scatterers(k).is_moving)) for k in range(0, len(moving), 25)]
    assert sum(counts) > 0
    assert not any(dropped.frame_scatterers(k).is_moving.any() for k in range(0, len(dropped), 100))
    # A moving scatterer moves horizontally with the measured radial speed over ground.
    speeds = np.linalg.norm(moving.scatterers.moving_velocities_mps, axis=1)
    assert np.all(moving.scatterers.moving_velocities_mps[:, 2] == 0)
    assert np.median(speeds) > 0.3


def test_voxel_thinning_keeps_the_strongest_point_per_voxel():
    rng = np.random.default_rng(7)
    pos = np.column_stack([rng.uniform(0, 5, 3000), rng.uniform(0, 5, 3000), np.full(3000, 3.0)])
    rcs = rng.integers(-5, 5, 3000).astype(float)  # ties, broken by row
    rows = np.arange(3000)
    kept_pos, kept_rcs, kept_rows = drive_module._thin(pos, rcs, rows, 0.5)
    best: dict[tuple[int, ...], int] = {}
    for i in range(3000):  # reference: a plain loop
        key = tuple(np.floor(pos[i] / 0.5).astype(int))
        if key not in best or rcs[i] > rcs[best[key]]:
            best[key] = i
    assert sorted(best.values()) == kept_rows.tolist()
    np.testing.assert_array_equal(kept_pos, pos[kept_rows])
    # Thinning chunks, then their union, is thinning everything.
    parts = [drive_module._thin(pos[s], rcs[s], rows[s], 0.5) for s in (slice(0, 1000), slice(1000, 3000))]
    again = drive_module._thin(*(np.concatenate([p[i] for p in parts]) for i in range(3)), 0.5)
    np.testing.assert_array_equal(again[2], kept_rows)


def test_frames_are_made_lazily(scene1, small_config, monkeypatch):
    drive = Drive.from_sequence(scene1, small_config)
    calls = []
    real = drive_module.simulate_frame
    monkeypatch.setattr(drive_module, "simulate_frame", lambda *a, **k: calls.append(1) or real(*a, **k))
    frames = drive.frames(10)
    assert isinstance(frames, types.GeneratorType) and not calls
    first_two = list(itertools.islice(frames, 2))
    assert len(calls) == 2
    assert [f.start_time_s for f in first_two] == pytest.approx(list(drive.frame_times_s[10:12]))
    assert all(f.truth is not None for f in first_two)
    assert first_two[0].cube.shape == (64, 64, 128)
    np.testing.assert_allclose(first_two[1].truth.velocity_mps, drive.truth(11).velocity_mps)


def test_frames_are_reproducible(scene1, small_radar):
    config = DriveConfig(radar=small_radar, max_scatterers=5, seed=3)
    a = Drive.from_sequence(scene1, config).frame(42)
    b = Drive.from_sequence(scene1, config).frame(42)
    np.testing.assert_array_equal(a.cube, b.cube)


def test_strongest_range_doppler_cells_are_the_predicted_scatterers(scene1, small_config):
    """The frame's range-Doppler peaks sit where the geometry puts the scatterers."""
    radar = small_config.radar
    drive = Drive.from_sequence(scene1, small_config)
    n_isolated = 0
    for k in (1000, 3000, 6000, 9000):
        frame = drive.frame(k)
        scat = drive.frame_scatterers(k)
        spec = range_doppler_spectra(frame.cube, radar, window="hann")
        power = np.sum(np.abs(spec) ** 2, axis=0)  # (range bin, Doppler bin), over channels
        peaks = (power == maximum_filter(power, size=3, mode="wrap")) & (power > 1e-2 * power.max())
        m, n = np.nonzero(peaks)
        n = signed_doppler_bins(radar.n_chirps)[n]
        # Geometry: range and range rate of each scatterer at the frame's middle.
        t_mid = drive.mid_time_s(k)
        motion = drive.motion(k)
        pose = motion.poses([t_mid])[0]
        rel = scat.positions_at(t_mid) - pose[:3, 3]
        rng_m = np.linalg.norm(rel, axis=1)
        radial = np.sum(
            rel / rng_m[:, None] * (scat.velocities_mps - pose[:3, :3] @ motion.velocity_mps), axis=1
        )
        m_pred = rng_m / radar.range_resolution_m
        n_pred = radial / radar.velocity_resolution_mps()
        assert 1 <= m.size <= len(scat)
        for mk, nk in zip(m, n, strict=True):  # every strong cell is a scatterer
            assert np.min(np.hypot(m_pred - mk, n_pred - nk)) <= 1.0, (k, mk, nk)
        # every scatterer apart from the others (3 bins) is a strong cell
        apart = np.hypot(m_pred[:, None] - m_pred[None], n_pred[:, None] - n_pred[None]) + 1e9 * np.eye(
            len(scat)
        )
        isolated = np.flatnonzero(apart.min(axis=1) > 3.0)
        n_isolated += isolated.size
        for i in isolated:
            assert np.min(np.hypot(m - m_pred[i], n - n_pred[i])) <= 1.0, (k, m_pred[i], n_pred[i])
    assert n_isolated >= 2, n_isolated


def test_config_is_validated(small_radar):
    with pytest.raises(ConfigError, match="exceeds the radar's unambiguous range"):
        DriveConfig(max_range_m=100.0)
    with pytest.raises(ConfigError, match="azimuth_fov_deg must be at most 90"):
        DriveConfig(azimuth_fov_deg=120.0)
    with pytest.raises(ConfigError, match="moving must be 'moving' or 'drop'"):
        ScattererConfig(moving="static")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="voxel_m must be positive"):
        ScattererConfig(voxel_m=0.0)
    with pytest.raises(ConfigError, match="max_scatterers must be a positive integer"):
        DriveConfig(max_scatterers=0)


def test_frame_index_is_checked(drive1):
    with pytest.raises(ConfigError, match=r"frame index must be in \[0, "):
        drive1.truth(len(drive1))


@pytest.mark.skipif(not REAL_SEQUENCE.is_dir(), reason="RadarScenes sequence_105 not present")
def test_real_drive_scatterers_and_truth():
    drive = Drive.from_sequence(open_sequence(REAL_SEQUENCE))
    assert len(drive) > 6000
    assert drive.scatterers.n_static < drive.scatterers.n_static_detections / 2  # thinned
    k = 3000
    scat = drive.frame_scatterers(k)
    assert 0 < len(scat) <= 400
    truth = drive.truth(k)
    car = drive.car.twists([drive.mid_time_s(k)])[0]
    assert truth.velocity_mps[1] == pytest.approx(car[0] - car[5] * drive.config.mounting.y_m)
    assert truth.velocity_mps[0] == pytest.approx(-(car[1] + car[5] * drive.config.mounting.x_m))
    # The rear axle slips outwards in the turn by the stated compliance: vy = -D vx^2 wz.
    assert car[1] == pytest.approx(-drive.config.side_slip_rad_per_mps2 * car[0] ** 2 * car[5])

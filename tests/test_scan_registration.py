"""Yaw rate from registering consecutive scans: the ICP, its uncertainty, the filter's use of it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_recording import write_recording

from radar_odom.datasets import Scan, open_dataset
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.planar_odometry import PlanarTwistFilter, ScanVelocity, run_planar_odometry
from radar_odom.recording_odometry import OdometryJob, run_odometry
from radar_odom.scan_registration import (
    RegistrationConfig,
    ScanRegistration,
    YawRateMeasurement,
    register_planar,
)
from radar_odom.scenes.radarscenes import DEFAULT_MOUNTINGS

MOUNTINGS = dict(DEFAULT_MOUNTINGS)


def _rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _pair(rng, n=60, rotation=0.004, translation=(-1.1, 0.05), noise=0.05):
    """A static world seen twice: points ``p`` and ``R p + t`` with independent noise."""
    world = np.column_stack([rng.uniform(5, 50, n), rng.uniform(-30, 30, n)])
    prev = world + rng.normal(0, noise, world.shape)
    cur = world @ _rot(rotation).T + np.asarray(translation) + rng.normal(0, noise, world.shape)
    return prev, cur


@pytest.mark.parametrize("known_translation", [False, True])
def test_register_planar_recovers_a_known_motion_with_a_consistent_uncertainty(known_translation):
    """200 seeded pairs, 5 cm point noise, a rotation guess 3 mrad off (and, solving the
    translation, 5 cm off; held, the translation known to 1 cm): the rotation is unbiased and
    its error over the claimed standard deviation (the pairs' residuals, and the translation's
    uncertainty when held) has unit spread."""
    cfg = RegistrationConfig(yaw_model_error_rad=0.0)
    z, err = [], []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        prev, cur = _pair(rng)
        if known_translation:
            t_err = rng.normal(0.0, 0.01, 2)
            reg = register_planar(prev, cur, 0.004 + 0.003, np.array([-1.1, 0.05]) + t_err, cfg,
                                  translation_covariance=1e-4 * np.eye(2))
        else:
            reg = register_planar(prev, cur, 0.004 + 0.003, np.array([-1.05, 0.0]), cfg)
            np.testing.assert_allclose(reg.translation_m, [-1.1, 0.05], atol=0.05)
        assert reg is not None and reg.n_pairs >= 57  # a pair may share its nearest neighbour
        err.append(reg.rotation_rad - 0.004)
        z.append((reg.rotation_rad - 0.004) / reg.rotation_std_rad)
    err, z = np.asarray(err), np.asarray(z)
    assert abs(err.mean()) < 3 * err.std() / math.sqrt(err.size)
    assert 0.8 < z.std() < 1.25


def test_register_planar_ignores_unmatched_points_and_fails_when_too_few_match():
    rng = np.random.default_rng(1)
    prev, cur = _pair(rng, n=60)
    clutter = np.column_stack([rng.uniform(5, 50, 30), rng.uniform(-30, 30, 30)])  # seen once only
    reg = register_planar(np.vstack([prev, clutter]), cur, 0.004, np.array([-1.1, 0.05]))
    assert reg is not None and abs(reg.rotation_rad - 0.004) < 5 * reg.rotation_std_rad
    # A guess 10 m off: nothing within the gate.
    assert register_planar(prev, cur, 0.004, np.array([10.0, 0.0])) is None
    with pytest.raises(DataFormatError, match=r"\(n, 2\)"):
        register_planar(prev[:, 0], cur, 0.0, np.zeros(2))


def test_an_azimuth_offset_does_not_turn_a_registration_and_a_scale_error_turns_it_by_its_sensitivity():
    """The module's premise: a mounting (azimuth offset) error turns both scans alike; an
    azimuth-scale error s turns the registration by s times its stated sensitivity."""
    rng = np.random.default_rng(2)
    prev, cur = _pair(rng, n=80, noise=0.0, translation=(-1.0, 0.6))

    def seen(points, offset=0.0, scale=1.0):
        r, az = np.hypot(*points.T), np.arctan2(points[:, 1], points[:, 0])
        az = az * scale + offset
        return np.column_stack([r * np.cos(az), r * np.sin(az)])

    cfg = RegistrationConfig(yaw_model_error_rad=0.0)
    true = register_planar(prev, cur, 0.004, np.array([-1.0, 0.6]), cfg)
    offset = register_planar(seen(prev, 0.01), seen(cur, 0.01), 0.004, np.array([-1.0, 0.6]), cfg)
    assert offset.rotation_rad == pytest.approx(true.rotation_rad, abs=1e-9)
    scaled = register_planar(seen(prev, scale=1.03), seen(cur, scale=1.03), 0.004, np.array([-1.0, 0.6]), cfg)
    assert abs(true.scale_sensitivity_rad) > 0.005 and abs(true.azimuth_sweep_rad) > 0.005
    assert scaled.rotation_rad - true.rotation_rad == pytest.approx(0.03 * true.scale_sensitivity_rad, rel=0.1)


def _scan(points, t, sid=2):
    r, az = np.hypot(*points.T), np.arctan2(points[:, 1], points[:, 0])
    return Scan(t, sid, r, az, np.zeros(len(r)))


def test_scan_registration_keeps_one_scan_per_radar_and_gives_a_yaw_rate():
    rng = np.random.default_rng(3)
    prev, cur = _pair(rng, rotation=-0.1 * 0.075, translation=(-15 * 0.075, 0.0))
    reg = ScanRegistration()
    static = np.ones(len(prev), bool)
    assert reg.measure(_scan(prev, 1.0), static, np.array([15.0, 0.0]), 0.1) is None  # first scan
    m = reg.measure(_scan(cur, 1.075), static, np.array([15.0, 0.0]), 0.1)
    assert isinstance(m, YawRateMeasurement)
    assert m.std_radps >= RegistrationConfig().yaw_model_error_rad / 0.075
    assert m.interval_s == pytest.approx(0.075)
    # Another radar does not register against radar 2's scan; a gap breaks the chain.
    assert reg.measure(_scan(cur, 1.08, sid=3), static, np.array([15.0, 0.0]), 0.1) is None
    assert reg.measure(_scan(cur, 1.5), static, np.array([15.0, 0.0]), 0.1) is None


def test_the_yaw_rate_comes_from_the_points_not_the_guess_and_a_skipped_scan_keeps_the_reference():
    """No model error, a guess 0.05 rad/s off: the measured yaw rate is the true one within the
    pairs' uncertainty (about 0.002 rad/s here), far from the guess. A scan skipped (None) in
    between leaves the earlier scan the reference, over the longer interval."""
    rng = np.random.default_rng(5)
    prev, cur = _pair(rng, rotation=-0.1 * 0.15, translation=(-15 * 0.15, 0.0), noise=0.02)
    static = np.ones(len(prev), bool)
    reg = ScanRegistration(RegistrationConfig(yaw_model_error_rad=0.0, max_azimuth_sweep_rad=1.0))
    v = np.array([15.0, 0.0])
    assert reg.measure(_scan(prev, 1.0), static, v, 0.05) is None
    assert reg.measure(_scan(prev, 1.075), None, v, 0.05) is None  # skipped: not the new reference
    m = reg.measure(_scan(cur, 1.15), static, v, 0.05)
    assert m is not None and m.interval_s == pytest.approx(0.15)
    assert m.std_radps < 0.01
    assert abs(m.yaw_rate_radps - 0.1) < 4 * m.std_radps  # the guess was 0.05 away


def test_a_registration_whose_points_swept_too_far_in_azimuth_gives_nothing():
    rng = np.random.default_rng(4)
    near = np.column_stack([rng.uniform(3, 8, 60), rng.uniform(-6, 6, 60)])  # close: a large sweep
    moved = near + np.array([0.0, -1.5])  # a side-looking radar's view: the world passes across
    reg = ScanRegistration(RegistrationConfig(max_azimuth_sweep_rad=0.05))
    static = np.ones(60, bool)
    reg.measure(_scan(near, 0.0), static, np.array([0.0, 20.0]), 0.0)
    assert reg.measure(_scan(moved, 0.075), static, np.array([0.0, 20.0]), 0.0) is None
    wide = ScanRegistration(RegistrationConfig(max_azimuth_sweep_rad=1.0))
    wide.measure(_scan(near, 0.0), static, np.array([0.0, 20.0]), 0.0)
    assert wide.measure(_scan(moved, 0.075), static, np.array([0.0, 20.0]), 0.0) is not None


def test_the_filter_takes_registrations_only_when_made_for_them_and_gates_outliers():
    m = YawRateMeasurement(1.0, 2, 0.05, 0.03, 0.075, 50, 0.01)
    with pytest.raises(ConfigError, match="registrations=True"):
        PlanarTwistFilter(MOUNTINGS).update_yaw_rate(m)
    filt = PlanarTwistFilter(MOUNTINGS, registrations=True)
    assert filt.update_yaw_rate(m) == (False, pytest.approx(math.nan, nan_ok=True))  # no twist yet
    for k in range(30):
        filt.update(ScanVelocity(0.02 * k, 2, np.array([9.06, -4.23]), np.eye(2) * 1e-3, 50, 60, True))
    w0 = filt._twist()[0][2]
    used, nis = filt.update_yaw_rate(YawRateMeasurement(0.6, 2, w0 + 1.0, 0.03, 0.075, 50, 0.01))
    assert not used and nis > 10.83  # chi-square(1)'s 99.9 % point
    used, _ = filt.update_yaw_rate(YawRateMeasurement(0.6, 2, w0 + 0.02, 0.03, 0.075, 50, 0.01))
    assert used and filt._twist()[0][2] > w0
    with pytest.raises(ConfigError, match="registrations"):
        list(run_planar_odometry([], MOUNTINGS, twist_filter=PlanarTwistFilter(MOUNTINGS), registration=RegistrationConfig()))
    with pytest.raises(ConfigError, match="'auto'"):
        list(run_planar_odometry([], MOUNTINGS, registration="on"))
    # "auto" follows a given filter: none made for registrations, none run, and it says so.
    with pytest.warns(UserWarning, match="Doppler alone"):
        assert list(run_planar_odometry([], MOUNTINGS, twist_filter=PlanarTwistFilter(MOUNTINGS))) == []


def test_registration_removes_the_yaw_rate_bias_of_a_common_mounting_error(tmp_path):
    """All four radars mounted 3 mrad off their stated yaw, a 40-s drive through a static world:
    the Doppler sees a yaw-rate bias of about v delta / x (15 m/s, 3.7 m: 0.012 rad/s) and
    drifts; registering consecutive scans, which no mounting error turns, removes it
    (measured: Doppler alone -0.015 rad/s and 17.4 %, registered -0.0007 rad/s and 0.8 %)."""
    seq = write_recording(tmp_path, duration_s=40.0, world_points=1500, noise_mps=0.03,
                          mounting_yaw_errors_rad={sid: 0.003 for sid in MOUNTINGS})
    ds = open_dataset(seq)
    doppler = run_odometry(ds, tmp_path / "doppler", OdometryJob(registration=None), figures=False)
    registered = run_odometry(ds, tmp_path / "registered", OdometryJob(), figures=False)
    d, r = doppler["metrics"], registered["metrics"]
    assert d["yaw_rate_mean_error_radps"] < -0.008 and d["drift_percent"] > 10.0
    assert abs(r["yaw_rate_mean_error_radps"]) < 0.003 and r["drift_percent"] < 3.0
    assert r["yaw_rate_rmse_radps"] < d["yaw_rate_rmse_radps"]
    assert registered["registrations_accepted"] > 0.5 * registered["scans"] / 2  # the front radars' at least
    # Uncertainty: never overconfident on a world cleaner than the stated model error.
    assert r["twist_nees_mean"] < 4.0 and r["pose_nees_mean"] < 6.0


def test_bad_registration_inputs_get_clear_errors():
    reg = ScanRegistration()
    scan = Scan(0.0, 2, np.full(10, 20.0), np.linspace(-0.5, 0.5, 10), np.zeros(10))
    with pytest.raises(DataFormatError, match="boolean mask of the scan's 10 detections"):
        reg.measure(scan, np.ones(9, bool), np.array([15.0, 0.0]), 0.0)
    with pytest.raises(DataFormatError, match="finite"):
        reg.measure(scan, np.ones(10, bool), np.array([np.nan, 0.0]), 0.0)
    with pytest.raises(DataFormatError, match="finite"):
        reg.measure(scan, np.ones(10, bool), np.array([15.0, 0.0]), math.inf)
    with pytest.raises(DataFormatError, match="must not be negative"):
        Scan(0.0, 2, np.array([5.0, -1.0]), np.zeros(2), np.zeros(2))
    with pytest.raises(ConfigError, match="final_gate_m"):
        RegistrationConfig(final_gate_m=2.0)
    with pytest.raises(ConfigError, match="translation_from_doppler"):
        RegistrationConfig(translation_from_doppler=1)


@pytest.mark.parametrize("yaw_rate", [-0.4, 0.4])
def test_a_steady_arc_is_registered_without_bias(yaw_rate):
    """Noise-free: a radar 25 deg off the car's axis on a steady arc (10 m/s, +-0.4 rad/s), the
    guess exact. The held translation is the arc's chord; using the end-of-interval rotation
    instead would bias the yaw rate by about v dt / (2 r) of it (a few mrad/s here)."""
    rng = np.random.default_rng(6)
    world = np.column_stack([rng.uniform(3, 15, 80), rng.uniform(-10, 10, 80)])  # near: a large lever effect
    dt, speed, yaw = 0.075, 10.0, math.radians(25)
    v = speed * np.array([math.cos(yaw), -math.sin(yaw)])  # the sensor's velocity in its frame

    def pose(t):
        """Sensor position and heading in the first scan's frame after t on the arc."""
        theta = yaw_rate * t
        chord = np.array([math.sin(theta), 1 - math.cos(theta)]) / yaw_rate  # unit speed along x
        vx, vy = v / speed
        return speed * np.array([vx * chord[0] - vy * chord[1], vy * chord[0] + vx * chord[1]]), theta

    def seen(t):
        p, theta = pose(t)
        return (world - p) @ _rot(theta)  # world points in the sensor frame at t (R(-theta) (w - p))

    reg = ScanRegistration(RegistrationConfig(max_azimuth_sweep_rad=1.0))
    static = np.ones(len(world), bool)
    reg.measure(_scan(seen(0.0), 1.0), static, v, yaw_rate)
    m = reg.measure(_scan(seen(dt), 1.0 + dt), static, v, yaw_rate)
    assert m is not None
    assert abs(m.yaw_rate_radps - yaw_rate) < 1e-4


def test_the_yaw_acceleration_model_is_discretised_exactly():
    """The Singer model's transition and process noise against the Van Loan discretisation of
    the continuous model (yaw rate the integral of an Ornstein-Uhlenbeck acceleration), for a
    scan interval and for a gap near the 1-s reset."""
    from scipy.linalg import expm

    from radar_odom.planar_odometry import FilterConfig

    cfg = FilterConfig()
    tau = cfg.yaw_acceleration_correlation_s
    for dt in (0.019, 0.9):
        filt = PlanarTwistFilter(MOUNTINGS, cfg)
        filt.update(ScanVelocity(0.0, 2, np.array([9.06, -4.23]), np.eye(2) * 1e-3, 50, 60, True))
        sigma = cfg.yaw_acceleration_std_radps2
        assert sigma > 0
        qc = 2 * sigma**2 / tau
        filt._predict(dt)
        j = filt._yaw_acc
        f, q = filt._ekf.F[np.ix_([2, j], [2, j])], filt._ekf.Q[np.ix_([2, j], [2, j])]
        a = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
        big = expm(np.block([[-a, np.diag([0.0, qc])], [np.zeros((2, 2)), a.T]]) * dt)
        phi = big[2:, 2:].T
        np.testing.assert_allclose(f, phi, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(q, phi @ big[:2, 2:], rtol=1e-9, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(q) >= -1e-18)


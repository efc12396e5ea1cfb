"""Radar-inertial odometry (``gtsam-imu``) against an IMU with the errors of a real one.

The IMU is simulated with drawn initial biases, scale factors, misalignment and a 5 ms time
offset (:class:`ImuErrors` defaults); the radar at the seeded drive's mounting with
:data:`DEFAULT_RADAR_STD` noise, or Doppler-only (rotation variance 1e6).
"""

import json
from dataclasses import replace

import gtsam
import numpy as np
import pytest

from radar_odom.egomotion.base import EgoMotion
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.fusion import FusionConfig, Trajectory, VehicleModel, fuse, make_steps, pose_errors
from radar_odom.fusion.api import make_backend
from radar_odom.fusion.base import interval_bounds
from radar_odom.fusion.graph import X
from radar_odom.fusion.imu import (
    UNOBSERVED_VARIANCE,
    GraphImu,
    ImuErrors,
    ImuMeasurements,
    ImuNoise,
    V,
    _RadarModel,
    error_radar_twist,
    error_vehicle_velocity,
    radar_twist_factor,
    simulate_imu,
    time_offset_covariance,
)
from radar_odom.fusion.synthetic import (
    DEFAULT_RADAR_STD,
    SCENARIO_EXTRINSICS as EXTRINSICS,
    SCENARIO_IMU_RATE_HZ as IMU_RATE_HZ,
    seeded_drive,
    simulate_estimates,
    smooth_drive,
)
from radar_odom.motion import se3_log

SEED = 12
"""One generator for the IMU (errors, bias walk, white noise) and then the radar estimates."""
DOF = 6
"""Degrees of freedom of a pose error (translation, rotation)."""
NEES_FACTOR = 2.0
"""The smoothed trajectory's mean NEES must lie within this factor of ``DOF``: the errors of
one drive are strongly correlated along it (a handful of independent samples), so a mean
NEES off by more than 2 says the covariances are wrong, not that the drive was unlucky."""


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _nees(traj, truth_poses):
    """Per-pose NEES of the right perturbation ``Log(T_est^-1 T_true)`` (pose 0 is the prior)."""
    out = []
    for k in range(1, len(traj)):
        e = se3_log(np.linalg.inv(traj.poses[k]) @ truth_poses[k])
        out.append(e @ np.linalg.solve(traj.covariances[k], e))
    return np.array(out)


def _doppler_only(estimates):
    """The same velocities with the rotation unobserved (what a Doppler-only estimator reports)."""
    cov = np.diag(np.r_[DEFAULT_RADAR_STD[:3] ** 2, [1e6] * 3])
    return [EgoMotion(e.time_s, e.velocity_mps, np.zeros(3), cov, e.n_detections, True, e.method) for e in estimates]


def _run(steps, imu, config=None):
    """Online poses (as returned by ``add``) and the smoothed trajectory of one ``gtsam-imu`` run."""
    backend = GraphImu(None, config, imu=imu)
    online = [backend.add(step) for step in steps]
    smoothed = backend.trajectory()
    poses = np.array([np.eye(4)] + [p.pose for p in online])
    covs = np.array([np.eye(6) * 1e-12] + [p.covariance for p in online])
    return Trajectory(smoothed.times_s, poses, covs, "gtsam-imu"), smoothed, backend


@pytest.fixture(scope="module")
def drive():
    truth, times, truth_poses, _ = seeded_drive()
    rng = np.random.default_rng(SEED)
    imu = simulate_imu(truth, IMU_RATE_HZ, 0.0, interval_bounds(times)[-1], rng, errors=ImuErrors())
    estimates = simulate_estimates(truth, times, DEFAULT_RADAR_STD, rng, extrinsics=EXTRINSICS)
    return truth, times, truth_poses, imu, estimates


@pytest.fixture(scope="module")
def full_runs(drive):
    _, _, truth_poses, imu, estimates = drive
    online, smoothed, backend = _run(make_steps(estimates, EXTRINSICS), imu)
    dead = fuse(estimates, "dead-reckoning", extrinsics=EXTRINSICS)
    return {"online": online, "smoothed": smoothed, "dead-reckoning": dead, "backend": backend}


@pytest.fixture(scope="module")
def doppler_runs(drive):
    _, _, truth_poses, imu, estimates = drive
    doppler = _doppler_only(estimates)
    online, smoothed, _ = _run(make_steps(doppler, EXTRINSICS), imu)
    dead = fuse(doppler, "dead-reckoning", extrinsics=EXTRINSICS)
    return {"online": online, "smoothed": smoothed, "dead-reckoning": dead}


def test_backend_capabilities():
    assert GraphImu.modes == ("online", "smoothed")
    assert GraphImu.needs_imu is True
    assert GraphImu.name == "gtsam-imu"


@pytest.mark.parametrize("mode", ["online", "smoothed"])
def test_beats_dead_reckoning_in_position(drive, full_runs, mode):
    truth_poses = drive[2]
    dead = _rms(pose_errors(full_runs["dead-reckoning"], truth_poses)[0])
    fused_pos, fused_rot = pose_errors(full_runs[mode], truth_poses)
    assert _rms(fused_pos) < dead
    assert _rms(fused_rot) < _rms(pose_errors(full_runs["dead-reckoning"], truth_poses)[1])


@pytest.mark.parametrize("mode", ["online", "smoothed"])
def test_doppler_only_estimates_beat_dead_reckoning(drive, doppler_runs, mode):
    truth_poses = drive[2]
    dead_pos, dead_rot = pose_errors(doppler_runs["dead-reckoning"], truth_poses)
    pos, rot = pose_errors(doppler_runs[mode], truth_poses)
    # Dead reckoning of Doppler-only twists has no rotation but the 1 rad/s prior's zero: the
    # drive turns by ~1 rad, so its heading error is of that order; the gyro keeps it at mrad.
    assert _rms(rot) < 0.1 * _rms(dead_rot)
    # rad: a gyro bias of 1e-3 rad/s over 6 s, plus the bias walk that covers the gyro's
    # scale error under the car's stated angular accelerations, with room
    assert _rms(rot) < 0.015
    assert _rms(pos) < _rms(dead_pos)


def test_smoothed_nees_is_consistent(drive, full_runs):
    nees = _nees(full_runs["smoothed"], drive[2])
    assert DOF / NEES_FACTOR < nees.mean() < DOF * NEES_FACTOR


def test_online_covariance_is_the_newest_poses(drive):
    # Quadratic loss: with the default Huber loss the lazily relinearised online weights
    # differ from the converged ones, and the last poses by about a centimetre.
    _, _, _, imu, estimates = drive
    plain = FusionConfig(robust="none")
    online, smoothed, _ = _run(make_steps(estimates, EXTRINSICS, plain), imu, plain)
    assert online.covariances.shape == smoothed.covariances.shape == (len(drive[1]) + 1, 6, 6)
    # the last pose has seen every step in both modes: same estimate, same uncertainty
    # (to 1 mm, 1 mrad: iSAM2 relinearises lazily; the pose std is ~3 cm)
    np.testing.assert_allclose(online.poses[-1], smoothed.poses[-1], atol=1e-3)
    np.testing.assert_allclose(np.diag(online.covariances[-1]), np.diag(smoothed.covariances[-1]), rtol=0.05)
    # earlier poses gain from the future in the smoother
    mid = len(online) // 2
    assert np.trace(smoothed.covariances[mid]) < np.trace(online.covariances[mid])


def test_biases_after_trajectory(full_runs, drive):
    biases = full_runs["backend"].biases()
    assert biases.shape == (len(drive[1]) + 1, 6)
    imu = drive[3]
    # the gyro bias is observed through the radar's rotation: within 3 sigma of the prior width
    assert np.all(np.abs(biases[:, 3:] - imu.true_bias[0, 3:]) < 3 * imu.noise.gyro_bias_prior_std + 1e-3)
    with pytest.raises(EstimationError, match="expected trajectory"):
        GraphImu(None, None, imu=imu).biases()


def test_fixed_lag_window_keeps_the_online_estimate_and_no_graph(drive, full_runs):
    _, times, truth_poses, imu, estimates = drive
    steps = make_steps(estimates, EXTRINSICS)
    full = full_runs["online"].poses[1:]
    # a window longer than the drive marginalises nothing: the same updates as full iSAM2
    long = GraphImu(None, None, imu=imu, lag_s=2 * (times[-1] - times[0]))
    np.testing.assert_array_equal(np.array([long.add(s).pose for s in steps]), full)
    window = GraphImu(None, None, imu=imu, lag_s=1.0)
    online, last_seen = [], {}
    for s in steps:
        online.append(window.add(s).pose)
        estimate = window.isam.calculateEstimate()
        for j in range(len(online) + 1):
            if estimate.exists(X(j)):
                last_seen[j] = estimate.atPose3(X(j)).matrix()
    online = np.array(online)
    # marginalising what left the 1 s window moves the newest pose by far less than its
    # ~3 cm standard deviation (measured 5 mm on this drive)
    assert np.max(np.linalg.norm(online[:, :3, 3] - full[:, :3, 3], axis=1)) < 0.02
    assert window.graph.size() == 0  # no copy of the graph: memory bounded by the window
    traj = window.trajectory()
    assert len(traj) == len(times) + 1 and traj.covariances is None
    np.testing.assert_array_equal(traj.poses[-1], online[-1])
    # each pose as it left the window (its last estimate there), not as first estimated
    np.testing.assert_array_equal(traj.poses, np.array([last_seen[j] for j in range(len(traj))]))
    assert np.max(np.abs(traj.poses[1:-1, :3, 3] - online[:-1, :3, 3])) > 1e-4
    # the window stays bounded: about lag / dt boundaries of three variables each
    n_window = window.isam.calculateEstimate().size()
    assert n_window <= 3 * (1.0 / (times[1] - times[0]) + 3)
    assert window.biases().shape == (len(times) + 1, 6)
    with pytest.raises(EstimationError, match="lag_s None to optimise"):
        window.optimize()
    for bad in (0.0, -1.0, float("nan"), True, "2"):
        with pytest.raises(ConfigError, match="lag_s None or > 0"):
            GraphImu(None, None, imu=imu, lag_s=bad)
    assert GraphImu(None, None, imu=imu, lag_s=np.float32(2.0)).lag_s == 2.0
    with pytest.raises(ConfigError, match="lag_s at least one step"):
        GraphImu(None, None, imu=imu, lag_s=0.005).add(steps[0])  # the step is 0.02 s


@pytest.mark.parametrize("backend", ["ekf-imu", "gtsam-imu"])
def test_a_stated_clock_offset_loosens_the_radar_updates(drive, backend):
    # the same IMU samples, stated with and without a clock offset: only the radar
    # measurements' covariance differs (the bias prior does not), and the poses with it
    _, _, truth_poses, imu, estimates = drive
    steps = make_steps(estimates, EXTRINSICS)[:60]
    runs = {}
    for offset in (0.0, 0.02):
        stated = replace(imu, noise=replace(imu.noise, time_offset_std_s=offset))
        fusion = make_backend(backend, None, None, imu=stated)
        runs[offset] = np.array([fusion.add(s).pose for s in steps])
    assert np.max(np.abs(runs[0.02][:, :3, 3] - runs[0.0][:, :3, 3])) > 1e-5


def test_simulated_imu_is_seeded_and_states_its_errors(drive):
    truth, times = drive[0], drive[1]
    end = interval_bounds(times)[-1]
    a = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(3), errors=ImuErrors())
    b = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(3), errors=ImuErrors())
    c = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(4), errors=ImuErrors())
    np.testing.assert_array_equal(a.accel_mps2, b.accel_mps2)
    np.testing.assert_array_equal(a.gyro_radps, b.gyro_radps)
    assert a.summary() == b.summary()
    assert not np.allclose(a.gyro_radps, c.gyro_radps)
    assert a.simulated.initial_bias.tolist() != c.simulated.initial_bias.tolist()

    summary = json.loads(json.dumps(a.summary()))  # JSON round trip
    sim = summary["simulated"]
    assert sim["time_offset_s"] == pytest.approx(0.005)
    assert np.array(sim["accel_misalignment"]).shape == (3, 3)
    noise = ImuNoise()
    # drawn from the stated distributions (5 sigma: fails for a wrong scale, not by chance)
    assert np.all(np.abs(sim["initial_bias"]) < 5 * noise.bias_prior_std)
    assert 0 < np.max(np.abs(sim["accel_scale"] + sim["gyro_scale"])) < 5e-3
    off = ~np.eye(3, dtype=bool)
    assert 0 < np.max(np.abs(np.array(sim["gyro_misalignment"])[off])) < 5e-3
    # the realised bias is the first sample's bias
    np.testing.assert_allclose(a.true_bias[0], sim["initial_bias"])
    # the noise model states the errors' magnitudes
    assert summary["noise"]["scale_factor_std"] == 1e-3 and summary["noise"]["time_offset_std_s"] == 0.005


def test_errors_change_the_measurements_as_modelled(drive):
    truth, times = drive[0], drive[1]
    end = interval_bounds(times)[-1]
    quiet = ImuNoise(1e-12, 1e-12, 1e-12, 1e-12)
    ideal = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(5), noise=quiet)
    only_scale = ImuErrors(initial_bias=False, misalignment_std_rad=0.0, time_offset_s=0.0)
    scaled = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(5), noise=quiet, errors=only_scale)
    s = scaled.simulated
    np.testing.assert_allclose(scaled.gyro_radps, ideal.gyro_radps * (1 + s.gyro_scale), atol=1e-9)
    np.testing.assert_allclose(scaled.accel_mps2, ideal.accel_mps2 * (1 + s.accel_scale), atol=1e-9)
    # switching one error off keeps the other draws: same scale factors with or without misalignment
    both = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(5), noise=quiet,
                        errors=replace(only_scale, misalignment_std_rad=1e-3))
    np.testing.assert_array_equal(both.simulated.gyro_scale, s.gyro_scale)
    # a time offset: the sample stamped t is the ideal sample at t - offset
    late = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(5), noise=quiet,
                        errors=ImuErrors(False, 0.0, 0.0, 2 / IMU_RATE_HZ))
    np.testing.assert_allclose(late.gyro_radps[10:], ideal.gyro_radps[8:-2], atol=1e-9)
    # an explicit initial bias wins over the drawn one
    given = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, np.random.default_rng(5), noise=quiet,
                         initial_bias=[0.1, 0, 0, 0, 0, 0], errors=ImuErrors())
    np.testing.assert_allclose(given.simulated.initial_bias, [0.1, 0, 0, 0, 0, 0])


def test_covering_noise_widens_what_the_errors_need():
    stated = ImuErrors().stated(ImuNoise())
    cover = stated.covering(FusionConfig().dynamics)
    assert cover.scale_factor_std == cover.misalignment_std_rad == 0
    assert cover.accel_bias_prior_std > stated.accel_bias_prior_std  # the accelerometer's errors act on gravity
    assert cover.gyro_bias_random_walk > stated.gyro_bias_random_walk
    assert cover.accel_bias_random_walk > stated.accel_bias_random_walk
    # a clock offset is no bias: it stays stated for the radar factors, the bias prior unchanged
    assert cover.time_offset_std_s == stated.time_offset_std_s == 0.005
    assert cover.gyro_bias_prior_std == stated.gyro_bias_prior_std
    assert ImuNoise().covering(FusionConfig().dynamics) == ImuNoise()  # nothing stated: unchanged
    only_offset = replace(ImuNoise(), time_offset_std_s=0.005)
    assert only_offset.covering(FusionConfig().dynamics) == only_offset


def test_time_offset_covariance_is_the_offset_times_the_twists_rate_of_change():
    # smooth body twist (analytic derivative), a noiseless 500 Hz IMU, radar on a lever arm
    truth, _ = smooth_drive(40, rate_hz=10.0, substeps=50)
    quiet = ImuNoise(1e-12, 1e-12, 1e-12, 1e-12, 1e-12, 1e-12)
    imu = simulate_imu(truth, 500.0, 0.0, 4.0, np.random.default_rng(0), noise=quiet)
    r_br, p_br = EXTRINSICS[:3, :3], EXTRINSICS[:3, 3]
    for t0 in (0.3, 1.1, 2.6, 3.4):
        t1 = t0 + 0.1
        tm = (t0 + t1) / 2
        pose, twist = truth.poses(np.array([tm]))[0], truth.twist_at(np.array([tm]))[0]
        v_dot = np.array([np.cos(0.5 * tm), 0.0, 0.0])
        tc = t1 - 0.1  # the gyro is differenced over [t1 - 0.2, t1] (causal, less noisy than one step)
        w_dot = np.array([0.018 * np.cos(0.9 * tc), -0.018 * np.sin(0.6 * tc), 0.1 * np.cos(0.4 * tc + 0.3)])
        expected = np.concatenate([r_br.T @ (v_dot + np.cross(w_dot, p_br)), r_br.T @ w_dot])
        delta = 0.005
        cov = time_offset_covariance(imu, t0, t1, pose[:3, :3], twist[:3], EXTRINSICS, delta)
        values, vectors = np.linalg.eigh(cov)
        assert values[:-1].max() < 1e-12 * values[-1]  # rank one: the offset is one number
        d = vectors[:, -1] * np.sqrt(values[-1]) / delta
        d *= np.sign(d @ expected)
        np.testing.assert_allclose(d, expected, rtol=0, atol=0.01 * np.linalg.norm(expected))
    assert not time_offset_covariance(imu, 0.3, 0.4, np.eye(3), np.zeros(3), None, 0.0).any()


def test_bad_inputs_are_rejected(drive):
    truth = drive[0]
    with pytest.raises(ConfigError, match="ImuErrors.scale_factor_std: expected a finite number >= 0, got -1"):
        ImuErrors(scale_factor_std=-1.0)
    with pytest.raises(ConfigError, match="ImuNoise.accel_noise_density: expected a finite positive number, got 0"):
        ImuNoise(accel_noise_density=0.0)
    with pytest.raises(ConfigError, match="expected errors=ImuErrors or None, got dict"):
        simulate_imu(truth, IMU_RATE_HZ, 0.0, 1.0, np.random.default_rng(0), errors={})
    with pytest.raises(ConfigError, match=r"initial_bias must have shape \(6,\), got \(3,\)"):
        simulate_imu(truth, IMU_RATE_HZ, 0.0, 1.0, np.random.default_rng(0), initial_bias=[0, 0, 0], errors=ImuErrors())
    with pytest.raises(DataFormatError, match=r"true_bias: expected shape \(2, 6\)"):
        ImuMeasurements([0.0, 1.0], np.zeros((2, 3)), np.zeros((2, 3)), true_bias=np.zeros((3, 6)))


def test_radar_factor_drops_unobserved_components(drive):
    steps = make_steps(_doppler_only(drive[4][:3]), EXTRINSICS)
    factor = radar_twist_factor((X(0), V(0), X(1), V(1)), steps[0], FusionConfig())
    assert factor.dim() == 3
    blind = replace(steps[0], radar_covariance=np.eye(6) * UNOBSERVED_VARIANCE)
    assert radar_twist_factor((X(0), V(0), X(1), V(1)), blind, FusionConfig()) is None


def test_vehicle_model_is_a_factor_of_its_own(drive):
    _, _, truth_poses, imu, estimates = drive
    n = 60
    vehicle = VehicleModel(slip_compliance_rad_per_mps2=0.0)  # the seeded drive's body does not slip
    config = FusionConfig(vehicle=vehicle)
    steps = make_steps(_doppler_only(estimates[:n]), EXTRINSICS, config)
    _, smoothed, backend = _run(steps, imu, config)
    lateral = np.array(
        [backend.result.atPose3(X(k)).rotation().matrix().T @ backend.result.atVector(V(k)) for k in range(n + 1)]
    )
    # Within three of the statement's (turn-loosened) standard deviations of zero.
    stds = [vehicle.lateral(step.twist[0], step.twist[5])[1] for step in steps]
    assert np.all(np.abs(lateral[1:, 1]) < 3 * np.array(stds))
    assert np.max(np.abs(lateral[:, 2])) < 3 * vehicle.vertical_std_mps
    pos, _ = pose_errors(smoothed, truth_poses[: n + 1])
    assert pos.max() < 0.05  # m over 1.2 s


# --- Jacobians against central differences (GTSAM right perturbations, (omega, p) order) ---

def _values(poses, vels):
    values = gtsam.Values()
    for k, (p, v) in enumerate(zip(poses, vels)):
        values.insert(X(k), p)
        values.insert(V(k), np.asarray(v, dtype=float))
    return values


def _eval(err, keys, values, with_jac):
    class _This:
        def keys(self):
            return keys

    jac = [None] * len(keys) if with_jac else None
    return err(_This(), values, jac), jac


def _numeric(err, keys, poses, vels, which, eps=1e-6):
    cols = []
    dim = 6 if which % 2 == 0 else 3
    for i in range(dim):
        out = []
        for sign in (1, -1):
            p, v = list(poses), [np.array(x, dtype=float) for x in vels]
            d = np.zeros(dim)
            d[i] = sign * eps
            if dim == 6:
                p[which // 2] = p[which // 2].compose(gtsam.Pose3.Expmap(d))
            else:
                v[which // 2] = v[which // 2] + d
            out.append(_eval(err, keys, _values(p, v), False)[0])
        cols.append((out[0] - out[1]) / (2 * eps))
    return np.column_stack(cols)


@pytest.mark.parametrize("observed", [np.arange(6), np.array([0, 1, 2])])
def test_radar_twist_factor_jacobians(observed):
    rng = np.random.default_rng(11)
    p0 = gtsam.Pose3.Expmap(rng.normal(size=6))
    poses = [p0, p0.compose(gtsam.Pose3.Expmap(rng.normal(size=6) * 0.05))]
    vels = [rng.normal(size=3) * 8, rng.normal(size=3) * 8]
    model = _RadarModel(rng.normal(size=observed.size), observed, EXTRINSICS[:3, :3], EXTRINSICS[:3, 3], 0.02)
    err = lambda this, values, jac: error_radar_twist(model, this, values, jac)  # noqa: E731
    keys = [X(0), V(0), X(1), V(1)]
    _, jac = _eval(err, keys, _values(poses, vels), True)
    for which in range(4):
        np.testing.assert_allclose(jac[which], _numeric(err, keys, poses, vels, which), rtol=1e-5, atol=1e-5)


def test_radar_twist_prediction_is_the_radar_twist_of_a_constant_body_twist():
    from radar_odom.fusion.base import adjoint
    from radar_odom.fusion.graph import to_gtsam_twist

    body = np.array([8.0, 0.3, -0.2, 0.05, -0.02, 0.3])
    dt = 0.02
    p0 = gtsam.Pose3.Expmap(np.array([0.1, 0.2, 0.3, 1.0, 2.0, 3.0]))
    p1 = p0.compose(gtsam.Pose3.Expmap(to_gtsam_twist(body) * dt))
    vels = [p.rotation().matrix() @ body[:3] for p in (p0, p1)]
    model = _RadarModel(np.zeros(6), np.arange(6), EXTRINSICS[:3, :3], EXTRINSICS[:3, 3], dt)
    pred, _ = _eval(partial_err(model), [X(0), V(0), X(1), V(1)], _values([p0, p1], vels), False)
    np.testing.assert_allclose(pred, adjoint(np.linalg.inv(EXTRINSICS)) @ body, atol=1e-9)


def partial_err(model):
    return lambda this, values, jac: error_radar_twist(model, this, values, jac)


@pytest.mark.parametrize("slip", [(0.0, 0.0), (0.0053, 0.3), (0.02, -0.5)])
def test_vehicle_velocity_factor_jacobians(slip):
    rng = np.random.default_rng(12)
    poses, vels = [gtsam.Pose3.Expmap(rng.normal(size=6))], [rng.normal(size=3) * 5]
    keys = [X(0), V(0)]
    err = lambda this, values, jac: error_vehicle_velocity(this, values, jac, slip=slip)  # noqa: E731
    value, jac = _eval(err, keys, _values(poses, vels), True)
    v_body = poses[0].rotation().matrix().T @ vels[0]
    d0, wz = slip
    np.testing.assert_allclose(value, [v_body[1] + d0 * v_body[0] * abs(v_body[0]) * wz, v_body[2]], atol=1e-12)
    for which in range(2):
        np.testing.assert_allclose(jac[which], _numeric(err, keys, poses, vels, which), atol=1e-6)


def test_vehicle_model_statement_loosens_in_a_turn():
    vehicle = VehicleModel()
    c, std = vehicle.lateral(10.0, 0.0)
    assert c == pytest.approx(vehicle.slip_compliance_rad_per_mps2 * 100.0)
    straight = np.hypot(vehicle.lateral_std_mps, vehicle.straight_slip_angle_std_rad * 10.0)
    assert std == pytest.approx(straight)  # straight road: the slip angle of straight driving
    assert vehicle.lateral(0.0, 0.3)[1] == pytest.approx(vehicle.lateral_std_mps)  # standing still
    _, turning = vehicle.lateral(10.0, 0.3)  # 3 m/s^2 of lateral acceleration
    assert turning == pytest.approx(np.hypot(straight, vehicle.slip_compliance_std_rad_per_mps2 * 30.0))
    # Reversing, the slip keeps its side of the turn: the coefficient changes sign, the std not.
    assert vehicle.lateral(-10.0, 0.3) == pytest.approx((-c, turning))
    # Passenger cars' 1.5-4.5 deg/g is D0 -+ sD.
    g = 9.80665
    lo = vehicle.slip_compliance_rad_per_mps2 - vehicle.slip_compliance_std_rad_per_mps2
    hi = vehicle.slip_compliance_rad_per_mps2 + vehicle.slip_compliance_std_rad_per_mps2
    assert np.degrees([lo * g, hi * g]) == pytest.approx([1.5, 4.5])
    with pytest.raises(ConfigError, match="slip_compliance_rad_per_mps2: expected a finite number, got True"):
        VehicleModel(slip_compliance_rad_per_mps2=True)
    with pytest.raises(ConfigError, match="slip_compliance_std_rad_per_mps2"):
        VehicleModel(slip_compliance_std_rad_per_mps2=0.0)


def test_body_prior_couples_the_lateral_velocity_with_the_yaw_rate():
    no_slip = FusionConfig(vehicle=VehicleModel(slip_compliance_rad_per_mps2=0.0))
    standing = no_slip.body_prior_information_at(np.zeros(6))
    np.testing.assert_allclose(standing, np.diag(no_slip.body_prior_information), rtol=1e-12)
    straight = no_slip.body_prior_information_at([10.0, 0, 0, 0, 0, 0])
    expected = np.diag(no_slip.body_prior_information)
    expected[1, 1] = 1 / no_slip.vehicle.lateral(10.0, 0.0)[1] ** 2
    np.testing.assert_allclose(straight, expected, rtol=1e-12)
    config = FusionConfig(vehicle=VehicleModel())
    turn = config.body_prior_information_at([10.0, 0, 0, 0, 0, 0.3])
    c, std = config.vehicle.lateral(10.0, 0.3)
    # The lateral statement vy + c wz: its row and the 1 rad/s rotation bound on wz.
    assert turn[1, 1] == pytest.approx(1 / std**2)
    assert turn[1, 5] == pytest.approx(c / std**2)
    assert turn[5, 5] == pytest.approx(c**2 / std**2 + 1.0)
    assert FusionConfig(twist_prior_std=None).body_prior_information_at(np.zeros(6)) is None


def test_rotation_the_gyro_contradicts_is_dropped(drive):
    """Estimates that claim a rotation 0.3 rad/s off with a 0.01 rad/s standard deviation (what
    a cell holding several scatterers can do) on every 20th step: the gyroscope's prediction
    rejects exactly those claims, keeps their velocity, and the trajectory stays as good as
    without them (within 10 %)."""
    _, _, truth_poses, imu, estimates = drive
    bad = set(range(15, len(estimates), 20))
    wrong = [
        EgoMotion(e.time_s, e.velocity_mps, e.angular_velocity_radps + (0.3 if k in bad else 0.0), e.covariance,
                  e.n_detections, True, e.method)
        for k, e in enumerate(estimates)
    ]
    no_robust = FusionConfig(robust="none")
    _, clean, _ = _run(make_steps(estimates, EXTRINSICS, no_robust), imu, no_robust)
    _, gated, backend = _run(make_steps(wrong, EXTRINSICS, no_robust), imu, no_robust)
    assert set(backend.rotation_rejected) == bad
    assert _rms(pose_errors(gated, truth_poses)[0]) < 1.1 * _rms(pose_errors(clean, truth_poses)[0])

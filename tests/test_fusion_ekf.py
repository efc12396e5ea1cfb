"""The filters: innovation gating of ``ekf``, the radar-inertial ``ekf-imu`` (its Jacobians
against numerical derivatives, its accuracy and its consistency on the seeded drive)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from radar_odom.egomotion.base import UNOBSERVED_VARIANCE, EgoMotion
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.fusion import FusionConfig, ImuMeasurements, ImuNoise, VehicleModel, fuse, make_steps, pose_errors, simulate_imu
from radar_odom.fusion.base import adjoint, interval_bounds
from radar_odom.fusion.ekf import EkfBackend, TwistEkf, innovation_gate, observed_components
from radar_odom.fusion.ekf_imu import (
    BA,
    BG,
    STATE_DIM,
    EkfImuBackend,
    ImuSegment,
    ImuState,
    imu_propagate,
    imu_reset_jacobian,
    imu_segments,
    imu_transition_jacobian,
    pose_perturbation_jacobian,
    radar_gyro_jacobian,
    radar_measurement,
    radar_measurement_jacobian,
    robust_inflation,
    so3_right_jacobian,
    vehicle_measurement,
    vehicle_statement,
    vehicle_measurement_jacobian,
)
from radar_odom.fusion.synthetic import (
    DEFAULT_RADAR_STD,
    SCENARIO_EXTRINSICS as EXTRINSICS,
    SCENARIO_IMU_RATE_HZ as IMU_RATE_HZ,
    SCENARIO_UPDATES as N_STEPS,
    seeded_drive,
    simulate_estimates,
)
from radar_odom.motion import se3_log, so3_exp, so3_log

RNG_SEED = 11
POSE_DOF = 6
GRAVITY = 9.81
OUTLIERS = list(range(20, 300, 25))
"""Steps whose radar noise is 30 times what the estimate reports."""


def _central(f, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.column_stack(cols)


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _random_state(rng):
    return ImuState(
        so3_exp(rng.normal(size=3)), rng.normal(size=3) * 10, np.array([8.0, 0.5, -0.2]) + rng.normal(size=3),
        rng.normal(size=3) * 0.05, rng.normal(size=3) * 1e-2,
    )


def _nees(traj, truth_poses):
    """Per-pose NEES of the right perturbation Log(T_est^-1 T_true) (first pose left out: exact)."""
    out = []
    for est, true, cov in zip(traj.poses[1:], truth_poses[1:], traj.covariances[1:]):
        e = se3_log(np.linalg.inv(est) @ true)
        out.append(e @ np.linalg.solve(cov, e))
    return np.array(out)


def _run(backend_cls, steps, **options):
    backend = backend_cls(None, options.pop("config", None), **options)
    for step in steps:
        backend.add(step)
    return backend


@pytest.fixture(scope="module")
def drive():
    return seeded_drive()


@pytest.fixture(scope="module")
def seeded_runs(drive):
    """dead-reckoning, ekf and ekf-imu on the seeded drive, radar noise seed 1 (as test_fusion_backends)."""
    truth, times, truth_poses, imu = drive
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(1), extrinsics=EXTRINSICS)
    return {
        name: fuse(est, name, extrinsics=EXTRINSICS, imu=imu if name == "ekf-imu" else None)
        for name in ("dead-reckoning", "ekf", "ekf-imu")
    }


@pytest.fixture(scope="module")
def outlier_steps(drive):
    truth, times, _, _ = drive
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(4), extrinsics=EXTRINSICS,
                             outliers=OUTLIERS, outlier_scale=30.0)
    return make_steps(est, EXTRINSICS)


# --- Jacobians against numerical derivatives -------------------------------------------


@pytest.mark.parametrize("scale", [1e-8, 0.5, 2.0])
def test_so3_right_jacobian_matches_numeric(scale):
    phi = np.random.default_rng(RNG_SEED).normal(size=3) * scale
    num = _central(lambda d: so3_log(so3_exp(phi).T @ so3_exp(phi + d)), np.zeros(3))
    np.testing.assert_allclose(so3_right_jacobian(phi), num, atol=1e-8)


def test_imu_transition_jacobian_matches_numeric():
    rng = np.random.default_rng(RNG_SEED)
    state = _random_state(rng)
    seg = ImuSegment(np.array([0.8, -0.3, 9.9]), np.array([0.1, -0.2, 0.5]), 0.05)  # a long piece: big 2nd-order terms
    nominal = imu_propagate(state, seg, GRAVITY)

    def error_after(dx):
        return nominal.local(imu_propagate(state.retract(dx), seg, GRAVITY))

    num = _central(error_after, np.zeros(STATE_DIM))
    np.testing.assert_allclose(imu_transition_jacobian(state, seg), num, atol=1e-7)


def test_imu_propagation_over_a_step_matches_the_product_of_jacobians(drive):
    """A whole radar step of IMU pieces (partial samples at both ends, 6 pieces): F_n ... F_1 against numeric."""
    _, _, _, imu = drive
    rng = np.random.default_rng(RNG_SEED + 1)
    state = _random_state(rng)
    segs = imu_segments(imu, 0.0123, 0.0391)
    assert len(segs) == 6 and np.isclose(sum(s.dt_s for s in segs), 0.0391 - 0.0123)

    def propagate(s):
        for seg in segs:
            s = imu_propagate(s, seg, GRAVITY)
        return s

    f = np.eye(STATE_DIM)
    s = state
    for seg in segs:
        f = imu_transition_jacobian(s, seg) @ f
        s = imu_propagate(s, seg, GRAVITY)
    nominal = propagate(state)
    num = _central(lambda dx: nominal.local(propagate(state.retract(dx))), np.zeros(STATE_DIM))
    np.testing.assert_allclose(f, num, atol=1e-7)


def test_radar_measurement_jacobians_match_numeric():
    rng = np.random.default_rng(RNG_SEED + 2)
    state, gyro = _random_state(rng), rng.normal(size=3) * 0.3
    h = lambda dx: radar_measurement(state.retract(dx), gyro, EXTRINSICS)  # noqa: E731
    np.testing.assert_allclose(radar_measurement_jacobian(state, gyro, EXTRINSICS), _central(h, np.zeros(STATE_DIM)), atol=1e-7)
    g = lambda w: radar_measurement(state, w, EXTRINSICS)  # noqa: E731
    np.testing.assert_allclose(radar_gyro_jacobian(EXTRINSICS), _central(g, gyro), atol=1e-8)


def test_radar_measurement_is_the_radar_twist_of_the_body_twist():
    """The radar twist the state predicts is Ad(T_br)^-1 of the body twist (base module's frames)."""
    rng = np.random.default_rng(RNG_SEED + 3)
    state = _random_state(rng)
    omega_body = rng.normal(size=3) * 0.3
    body = np.concatenate([state.rotation.T @ state.velocity_mps, omega_body])
    expected = adjoint(np.linalg.inv(EXTRINSICS)) @ body
    np.testing.assert_allclose(radar_measurement(state, omega_body + state.gyro_bias_radps, EXTRINSICS), expected, atol=1e-12)


def test_vehicle_measurement_jacobian_matches_numeric():
    state = _random_state(np.random.default_rng(RNG_SEED + 4))
    num = _central(lambda dx: vehicle_measurement(state.retract(dx)), np.zeros(STATE_DIM))
    np.testing.assert_allclose(vehicle_measurement_jacobian(state), num, atol=1e-7)


@pytest.mark.parametrize("compliance", [0.0, 0.0053, 0.02])
def test_vehicle_statement_jacobian_matches_numeric(compliance):
    state = _random_state(np.random.default_rng(RNG_SEED + 6))
    vehicle = VehicleModel(slip_compliance_rad_per_mps2=compliance)
    gyro = np.array([0.01, -0.02, 0.3])
    num = _central(lambda dx: -vehicle_statement(state.retract(dx), vehicle, gyro)[0], np.zeros(STATE_DIM))
    innovation, h, noise = vehicle_statement(state, vehicle, gyro)
    # every column but the gyroscope bias's: the slip term's yaw rate is held at the state's
    # bias (a compliance error would otherwise be averaged into the bias)
    keep = np.r_[0:12]
    np.testing.assert_allclose(h[:, keep], num[:, keep], atol=1e-6)
    assert not h[:, 12:].any()
    if compliance:
        assert np.abs(num[0, 14]) > 0.1  # the statement does depend on it
    v_body = state.rotation.T @ state.velocity_mps
    wz = gyro[2] - state.gyro_bias_radps[2]
    np.testing.assert_allclose(-innovation, [v_body[1] + compliance * v_body[0] * abs(v_body[0]) * wz, v_body[2]], atol=1e-12)
    assert noise[0, 0] == pytest.approx(vehicle.lateral(v_body[0], wz)[1] ** 2)


def test_pose_perturbation_jacobian_matches_numeric():
    state = _random_state(np.random.default_rng(RNG_SEED + 5))
    num = _central(lambda dx: se3_log(np.linalg.inv(state.pose) @ state.retract(dx).pose), np.zeros(STATE_DIM))
    np.testing.assert_allclose(pose_perturbation_jacobian(state), num, atol=1e-7)


def test_imu_reset_jacobian_matches_numeric():
    rng = np.random.default_rng(RNG_SEED + 6)
    state, dx_hat = _random_state(rng), rng.normal(size=STATE_DIM) * 0.3
    injected = state.retract(dx_hat)
    num = _central(lambda dx: injected.local(state.retract(dx)), dx_hat)
    g = imu_reset_jacobian(dx_hat)
    np.testing.assert_allclose(g, num, atol=1e-7)
    assert np.abs(g - np.eye(STATE_DIM)).max() > 0.05  # no reset (identity) would fail


# --- gating and marginalisation ----------------------------------------------------------


def test_observed_components_and_gate():
    cov = np.diag([1e-4, 1e-4, 1e-4, UNOBSERVED_VARIANCE, 1e4, 9.9e3])
    np.testing.assert_array_equal(observed_components(cov), [0, 1, 2, 5])
    gate = innovation_gate([3.0, 4.0], np.eye(2), 0.99)
    assert gate.nis == pytest.approx(25.0) and gate.dof == 2
    assert gate.threshold == pytest.approx(chi2.ppf(0.99, 2)) and gate.rejected and not gate.accepted
    assert innovation_gate([0.1, 0.1], np.eye(2), 0.99).accepted
    assert innovation_gate([30.0], np.eye(1), None).accepted
    empty = innovation_gate([], np.zeros((0, 0)), 0.99)
    assert not empty.accepted and not empty.rejected
    with pytest.raises(ConfigError, match=r"expected S of shape \(2, 2\), got \(3, 3\)"):
        innovation_gate([1.0, 2.0], np.eye(3), 0.99)
    with pytest.raises(ConfigError, match="gate_probability: expected in"):
        TwistEkf(np.eye(4), 1e-3, np.ones(6), gate_probability=1.0)


def test_ekf_marginalises_unobserved_components():
    """A Doppler-only twist (rotation variance 1e6) updates the velocity and leaves the rotation alone."""
    ekf = TwistEkf(np.eye(4), 1e-6, np.ones(6), gate_probability=0.9999)
    ekf.update([8.0, 0.0, 0.0, 0.1, 0.2, 0.3], np.diag([1e-4] * 3 + [1e-2] * 3))
    ekf.predict(0.02)
    before = ekf.twist
    gate = ekf.update([8.1, 0.0, 0.0, 50.0, 50.0, 50.0], np.diag([1e-4] * 3 + [UNOBSERVED_VARIANCE] * 3))
    assert gate.dof == 3 and gate.accepted
    np.testing.assert_allclose(ekf.twist[3:], before[3:], atol=1e-12)  # an unmarginalised update would move them
    assert ekf.twist[0] > before[0] + 0.03


def test_ekf_gate_rejects_injected_outliers(drive, outlier_steps):
    _, _, truth_poses, _ = drive
    gated = _run(EkfBackend, outlier_steps)
    ungated = _run(EkfBackend, outlier_steps, gate=False)
    # No false alarm (probability 1e-4 per step, 0.03 over the drive). A radar-only filter
    # predicts the twist with the car's stated dynamics (the yaw rate may change by about
    # 0.2 rad/s per 20 ms step), so an outlier of 30 sigma = 0.3 rad/s can hide in the
    # prediction's spread; most do not.
    assert set(gated.rejected_steps) <= set(OUTLIERS)
    assert len(gated.rejected_steps) >= len(OUTLIERS) // 2
    assert ungated.rejected_steps == []
    for k in gated.rejected_steps:
        assert gated.gates[k].nis > chi2.ppf(0.9999, 6)
    pos_gated = _rms(pose_errors(gated.trajectory(), truth_poses)[0])
    pos_ungated = _rms(pose_errors(ungated.trajectory(), truth_poses)[0])
    assert pos_gated < pos_ungated


def test_ekf_imu_gate_rejects_injected_outliers(drive, outlier_steps):
    _, _, truth_poses, imu = drive
    gated = _run(EkfImuBackend, outlier_steps, imu=imu)
    ungated = _run(EkfImuBackend, outlier_steps, imu=imu, gate=False)
    # The IMU prediction is tight: an outlier's NIS is ~1e3 against a threshold of 27.9
    # (missing one has negligible probability); a false alarm has probability 0.03 over the drive.
    assert gated.rejected_steps == OUTLIERS
    assert ungated.rejected_steps == []
    pos_gated = _rms(pose_errors(gated.trajectory(), truth_poses)[0])
    pos_ungated = _rms(pose_errors(ungated.trajectory(), truth_poses)[0])
    assert pos_gated < pos_ungated


@pytest.mark.parametrize(
    ("robust", "nis", "expected"),
    [("none", 100.0, 1.0), ("huber", 1.0, 1.0), ("huber", 16.0, 4.0 / 1.345), ("cauchy", 1.345**2, 2.0), ("cauchy", 0.0, 1.0)],
)
def test_robust_inflation_is_the_inverse_irls_weight(robust, nis, expected):
    assert robust_inflation(nis, robust, 1.345) == pytest.approx(expected, rel=1e-12)


def test_robust_inflation_errors():
    with pytest.raises(ConfigError, match="expected robust 'none', 'huber' or 'cauchy', got 'tukey'"):
        robust_inflation(1.0, "tukey", 1.345)
    with pytest.raises(ConfigError, match="expected a positive finite robust_k, got 0.0"):
        robust_inflation(1.0, "huber", 0.0)
    with pytest.raises(ConfigError, match="expected a finite non-negative NIS, got nan"):
        robust_inflation(float("nan"), "huber", 1.345)


def test_ekf_imu_robust_loss_limits_heavy_tailed_radar_errors(drive):
    """Every fifth radar step has twice the noise it reports: most pass the gate (NIS about 24
    against 27.9 on 6 components), so only the robust loss can discount them. Over six
    noise seeds the Huber filter's position error is the smaller on average (0.055 against
    0.064 m when written); with the loss off both runs would be the same filter."""
    truth, times, truth_poses, imu = drive
    errors = {"none": [], "huber": []}
    for seed in range(6):
        est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(seed), extrinsics=EXTRINSICS,
                                 outliers=list(range(3, N_STEPS, 5)), outlier_scale=2.0)
        for robust in errors:
            config = replace(FusionConfig(), robust=robust)
            run = _run(EkfImuBackend, make_steps(est, EXTRINSICS, config), imu=imu, config=config)
            errors[robust].append(_rms(pose_errors(run.trajectory(), truth_poses)[0]))
    assert np.mean(errors["huber"]) < 0.95 * np.mean(errors["none"])


# --- ekf-imu on the seeded drive ---------------------------------------------------------


def test_ekf_imu_beats_dead_reckoning(seeded_runs, drive):
    truth_poses = drive[2]
    pos = {name: _rms(pose_errors(traj, truth_poses)[0]) for name, traj in seeded_runs.items()}
    assert pos["ekf-imu"] < pos["dead-reckoning"]
    assert len(seeded_runs["ekf-imu"]) == N_STEPS + 1
    assert seeded_runs["ekf-imu"].backend == "ekf-imu"


def test_ekf_imu_pose_covariance_is_consistent(seeded_runs, drive):
    nees = _nees(seeded_runs["ekf-imu"], drive[2])
    assert POSE_DOF / 2 < nees.mean() < 2 * POSE_DOF


@pytest.mark.slow
def test_ekf_imu_nees_over_monte_carlo_runs(drive):
    """20 drives with their own IMU (noise, initial biases from the priors) and radar noise.

    A consistent filter has a NEES of 6 on average. One run's mean over time is dominated by
    its slowly drifting error (the spread of run means was 2.9 in a 20-run trial), so the
    mean of 20 runs has a standard deviation of about 0.65: the band is 6 +- 1.5 (2.3 sigma).
    """
    truth, times, truth_poses, _ = drive
    end = interval_bounds(times)[-1]
    rng = np.random.default_rng(100)
    noise = ImuNoise()
    means = []
    for _ in range(20):
        bias0 = np.concatenate([rng.normal(size=3) * noise.accel_bias_prior_std, rng.normal(size=3) * noise.gyro_bias_prior_std])
        imu = simulate_imu(truth, IMU_RATE_HZ, 0.0, end, rng, noise=noise, initial_bias=bias0)
        est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, rng, extrinsics=EXTRINSICS)
        means.append(_nees(_run(EkfImuBackend, make_steps(est, EXTRINSICS), imu=imu).trajectory(), truth_poses).mean())
    assert abs(np.mean(means) - POSE_DOF) < 1.5


def test_ekf_imu_noiseless_inputs_stay_well_inside_the_claimed_covariance(drive):
    truth, times, truth_poses, _ = drive
    est = simulate_estimates(truth, times, np.zeros(6), np.random.default_rng(0), extrinsics=EXTRINSICS)
    quiet = ImuNoise(1e-12, 1e-12, 1e-12, 1e-12)
    samples = simulate_imu(truth, IMU_RATE_HZ, 0.0, interval_bounds(times)[-1], np.random.default_rng(0), noise=quiet)
    imu = ImuMeasurements(samples.times_s, samples.accel_mps2, samples.gyro_radps)  # default noise model
    backend = _run(EkfImuBackend, make_steps(est, EXTRINSICS), imu=imu)
    traj = backend.trajectory()
    _, rot = pose_errors(traj, truth_poses)
    assert rot.max() < 1e-4
    # Only the start (velocity from the first step's midpoint twist) perturbs it: every pose's
    # NEES stays far below the 1.6 % quantile of chi2(6) (1.0) that noisy inputs reach.
    assert _nees(traj, truth_poses).max() < 1.0
    assert backend.rejected_steps == []


def test_ekf_imu_biases(drive):
    """The final bias estimates are within 4 of their own standard deviations of the truth."""
    truth, times, _, imu = drive
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(2), extrinsics=EXTRINSICS)
    backend = _run(EkfImuBackend, make_steps(est, EXTRINSICS), imu=imu)
    biases = backend.biases()
    assert biases.shape == (N_STEPS + 1, 6)
    cov = backend.filter.covariance
    std = np.sqrt(np.concatenate([np.diag(cov[BA, BA]), np.diag(cov[BG, BG])]))
    assert np.all(np.abs(biases[-1] - imu.true_bias[-1]) < 4 * std)
    assert np.all(std < [imu.noise.accel_bias_prior_std] * 3 + [imu.noise.gyro_bias_prior_std] * 3)


def test_ekf_imu_doppler_only_radar_ahead_of_the_body(drive):
    """Rotation unobserved (variance 1e6), radar 2 m ahead: the gyro gives the lever-arm term."""
    truth, times, truth_poses, imu = drive
    extrinsics = np.eye(4)
    extrinsics[:3, 3] = [2.0, 0.0, 0.0]
    vel_std = 0.05
    raw = simulate_estimates(truth, times, [vel_std] * 3 + [0.0] * 3, np.random.default_rng(8), extrinsics=extrinsics)
    cov = np.diag([vel_std**2] * 3 + [UNOBSERVED_VARIANCE] * 3)
    est = [EgoMotion(e.time_s, e.twist[:3], np.zeros(3), cov, e.n_detections, True, "doppler") for e in raw]
    backend = _run(EkfImuBackend, make_steps(est, extrinsics), imu=imu)
    assert {g.dof for g in backend.gates} == {3}
    assert backend.rejected_steps == []
    traj = backend.trajectory()
    pos, _ = pose_errors(traj, truth_poses)
    # Integrating the radar velocity alone with perfect attitude drifts by
    # sqrt(3) * 0.05 m/s * 0.02 s * sqrt(300) = 0.03 m at the end; the IMU's attitude adds less.
    assert _rms(pos) < 0.03
    assert _nees(traj, truth_poses).mean() < 2 * POSE_DOF
    dead = fuse(est, "dead-reckoning", extrinsics=extrinsics)  # rotation from the 1 rad/s prior only
    assert _rms(pos) < 0.1 * _rms(pose_errors(dead, truth_poses)[0])


def test_ekf_imu_with_the_vehicle_model(drive):
    truth, times, truth_poses, imu = drive
    config = FusionConfig(vehicle=VehicleModel(slip_compliance_rad_per_mps2=0.0))  # the drive does not slip
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(1), extrinsics=EXTRINSICS)
    free = _run(EkfImuBackend, make_steps(est, EXTRINSICS), imu=imu)
    car = _run(EkfImuBackend, make_steps(est, EXTRINSICS, config), imu=imu, config=config)
    # The truth has no side slip: the constraint shrinks the body's lateral velocity error.
    lateral = lambda b: abs(np.linalg.inv(b.filter.state.rotation) @ b.filter.state.velocity_mps)[1]  # noqa: E731
    assert lateral(car) < lateral(free) or lateral(car) < 0.01
    nees = _nees(car.trajectory(), truth_poses)
    assert POSE_DOF / 2 < nees.mean() < 2 * POSE_DOF


def test_ekf_imu_bridges_invalid_estimates_with_the_imu(drive):
    truth, times, truth_poses, imu = drive
    gaps = list(range(100, 110))
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(3), extrinsics=EXTRINSICS, invalid=gaps)
    backend = _run(EkfImuBackend, make_steps(est, EXTRINSICS), imu=imu)
    traj = backend.trajectory()
    assert np.flatnonzero(traj.bridged).tolist() == [k + 1 for k in gaps]
    assert all(backend.gates[k] is None for k in gaps) and backend.gates[99] is not None
    cov = traj.covariances[:, :3, :3]
    growth = np.trace(cov[110]) - np.trace(cov[100])
    assert growth > 0
    # Over the gap the position error changes by no more than 3 sigma of what the filter
    # claims it gained there (the pose errors are in the body frame, the trace is frame-free).
    err = traj.positions - truth_poses[:, :3, 3]
    assert np.linalg.norm(err[110] - err[100]) < 3 * np.sqrt(growth)


def test_ekf_imu_errors(drive):
    truth, times, _, imu = drive
    est = simulate_estimates(truth, times[:10], DEFAULT_RADAR_STD, np.random.default_rng(6))
    with pytest.raises(ConfigError, match="ekf-imu: expected imu=ImuMeasurements, got ndarray"):
        EkfImuBackend(None, None, imu=np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="expected imu=ImuMeasurements"):
        fuse(est, "ekf-imu")
    short = ImuMeasurements(imu.times_s[:5], imu.accel_mps2[:5], imu.gyro_radps[:5])
    with pytest.raises(DataFormatError, match=r"IMU covers \[0.000000, 0.025000\] s, expected it to cover \[0.020000, 0.040000\] s"):
        fuse(est, "ekf-imu", imu=short)
    assert EkfImuBackend.modes == ("online",) and EkfImuBackend.needs_imu

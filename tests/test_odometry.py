"""Online odometry: causal by construction, bounded by a fixed lag, equal to the batch path."""

import numpy as np
import pytest

from radar_odom.egomotion.base import UNOBSERVED_VARIANCE, EgoMotion
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.fusion import FusionConfig, VehicleModel, fuse, fuse_modes
from radar_odom.fusion.base import adjoint
from radar_odom.fusion.synthetic import DEFAULT_RADAR_STD, SCENARIO_EXTRINSICS, seeded_drive, simulate_estimates
from radar_odom.fusion.trajectory import pose_errors
from radar_odom.odometry import DEFAULT_LAG_S, RadarOdometry

PERIOD_S = 0.02  # the seeded drive's update period (50 Hz)


class _Replay:
    """An 'estimator' that hands out prepared estimates, one per frame call."""

    def __init__(self, estimates):
        self.estimates = list(estimates)

    def process_frame(self, frame):  # pragma: no cover - not used with register_estimate
        return self.estimates.pop(0)


@pytest.fixture(scope="module")
def drive():
    truth, times, truth_poses, imu = seeded_drive()
    estimates = simulate_estimates(
        truth, times, DEFAULT_RADAR_STD, np.random.default_rng(11), extrinsics=SCENARIO_EXTRINSICS, invalid=[40, 41, 120]
    )
    return truth_poses, estimates


def _online(estimates, backend, truth_poses, **kw):
    odo = RadarOdometry(_Replay([]), backend, extrinsics=SCENARIO_EXTRINSICS, initial_pose=truth_poses[0], **kw)
    return np.array([odo.register_estimate(e, PERIOD_S).pose.pose for e in estimates]), odo


def _changed(estimate: EgoMotion, delta: float) -> EgoMotion:
    return EgoMotion(
        estimate.time_s,
        estimate.velocity_mps + delta,
        estimate.angular_velocity_radps - delta / 10,
        estimate.covariance,
        estimate.n_detections,
        True,
        estimate.method,
    )


@pytest.mark.parametrize("backend", ["dead-reckoning", "ekf", "gtsam-isam2"])
def test_changing_estimate_k_changes_no_online_pose_before_k(drive, backend):
    truth_poses, estimates = drive
    k = 150
    other = list(estimates)
    other[k] = _changed(other[k], 0.5)
    other[k + 3] = EgoMotion.invalid(other[k + 3].time_s, 0, "dropped")
    a, _ = _online(estimates, backend, truth_poses)
    b, _ = _online(other, backend, truth_poses)
    np.testing.assert_array_equal(a[:k], b[:k])
    assert np.max(np.abs(a[k:, :3, 3] - b[k:, :3, 3])) > 1e-3  # and it does change the poses from k on


@pytest.mark.parametrize("backend", ["dead-reckoning", "ekf", "gtsam-isam2"])
def test_batch_online_mode_is_causal_too(drive, backend):
    truth_poses, estimates = drive
    k = 200
    other = list(estimates)
    other[k] = _changed(other[k], 0.3)
    kw = dict(extrinsics=SCENARIO_EXTRINSICS, initial_pose=truth_poses[0], mode="online")
    a, b = fuse(estimates, backend, **kw), fuse(other, backend, **kw)
    np.testing.assert_array_equal(a.poses[: k + 1], b.poses[: k + 1])  # pose k + 1 ends estimate k's step


def test_gtsam_imu_online_is_windowed_and_causal(drive):
    truth_poses, estimates = drive
    imu = seeded_drive()[3]
    k = 150
    other = list(estimates)
    other[k] = _changed(other[k], 0.5)
    a, odo = _online(estimates, "gtsam-imu", truth_poses, imu=imu)
    b, _ = _online(other, "gtsam-imu", truth_poses, imu=imu)
    assert odo.backend.lag_s == DEFAULT_LAG_S and odo.backend.graph.size() == 0  # bounded by default
    np.testing.assert_array_equal(a[:k], b[:k])
    assert np.max(np.abs(a[k:, :3, 3] - b[k:, :3, 3])) > 1e-3


def test_fixed_lag_online_matches_full_isam2(drive):
    truth_poses, estimates = drive
    lagged, odo = _online(estimates, "gtsam-isam2", truth_poses, lag_s=1.0)
    full, _ = _online(estimates, "gtsam-isam2", truth_poses, lag_s=None)
    via_fuse = fuse(estimates, "gtsam-isam2", mode="online", extrinsics=SCENARIO_EXTRINSICS, initial_pose=truth_poses[0])
    np.testing.assert_allclose(full, via_fuse.poses[1:], atol=1e-9)
    # Marginalising poses older than the lag changes the newest estimate by far less than
    # the radar noise integrates to over the drive (centimetres).
    assert np.max(np.abs(lagged[:, :3, 3] - full[:, :3, 3])) < 1e-3
    traj = odo.trajectory()
    assert len(traj) == len(estimates) + 1 and traj.covariances is not None
    assert traj.bridged[41] and traj.bridged[42] and not traj.bridged[43]


def test_smoothed_isam2_matches_batch_with_doppler_only_estimates(drive):
    truth_poses, estimates = drive
    doppler = [
        EgoMotion(
            e.time_s, e.velocity_mps, np.zeros(3), np.diag([0.05**2] * 3 + [UNOBSERVED_VARIANCE] * 3), 50, True
        )
        if e.valid
        else e
        for e in estimates
    ]
    cfg = FusionConfig(vehicle=VehicleModel())
    kw = dict(extrinsics=SCENARIO_EXTRINSICS, initial_pose=truth_poses[0], config=cfg)
    batch = fuse(doppler, "gtsam-batch", **kw)
    isam = fuse(doppler, "gtsam-isam2", mode="smoothed", **kw)
    assert np.max(np.linalg.norm(isam.positions - batch.positions, axis=1)) < 0.01
    assert np.linalg.norm(isam.positions[-1] - batch.positions[-1]) < 0.01


def test_online_trajectories_are_no_worse_than_dead_reckoning(drive):
    truth_poses, estimates = drive
    kw = dict(extrinsics=SCENARIO_EXTRINSICS, initial_pose=truth_poses[0])
    dr = fuse(estimates, "dead-reckoning", **kw)
    dr_rms = np.sqrt(np.mean(pose_errors(dr, truth_poses)[0] ** 2))
    for backend in ("ekf", "gtsam-isam2", "gtsam-batch"):
        for mode, traj in fuse_modes(estimates, backend, **kw).items():
            rms = np.sqrt(np.mean(pose_errors(traj, truth_poses)[0] ** 2))
            assert rms <= 1.05 * dr_rms, (backend, mode, rms, dr_rms)


def test_bad_use_gets_clear_errors(drive):
    truth_poses, estimates = drive
    with pytest.raises(ConfigError, match="no online mode"):
        RadarOdometry(_Replay([]), "gtsam-batch")
    with pytest.raises(ConfigError, match="expected an estimator"):
        RadarOdometry(42, "ekf")  # type: ignore[arg-type]
    odo = RadarOdometry(_Replay([]), "ekf")
    odo.register_estimate(estimates[5], PERIOD_S)
    with pytest.raises(DataFormatError, match="must increase"):
        odo.register_estimate(estimates[4], PERIOD_S)
    with pytest.raises(DataFormatError, match="expected a Frame"):
        odo.register_frame(estimates[6])  # type: ignore[arg-type]


def test_both_modes_from_one_run_are_the_online_and_the_smoothed_poses(drive):
    truth_poses, estimates = drive
    kw = dict(extrinsics=SCENARIO_EXTRINSICS, initial_pose=truth_poses[0])
    both = fuse_modes(estimates, "gtsam-isam2", **kw)
    online = fuse(estimates, "gtsam-isam2", mode="online", **kw)
    smoothed = fuse(estimates, "gtsam-isam2", mode="smoothed", **kw)
    np.testing.assert_allclose(both["online"].poses, online.poses, atol=1e-12)
    np.testing.assert_allclose(both["smoothed"].poses, smoothed.poses, atol=1e-9)
    assert np.max(np.abs(online.poses[:-5, :3, 3] - smoothed.poses[:-5, :3, 3])) > 1e-6  # they differ


def test_vehicle_model_gives_the_yaw_rate_of_a_doppler_only_radar_through_its_lever_arm():
    """A side-looking radar 2 m ahead of the rear axle measures vx and the lateral velocity
    yaw_rate * 2 m; with the car model the yaw rate follows from the latter, to within the
    radar's velocity noise over the lever arm; without it the yaw rate is just the 1 rad/s prior's 0."""
    from radar_odom.fusion.base import StepBuilder
    from radar_odom.motion import PiecewiseTwistTrajectory, so3_exp

    rng = np.random.default_rng(3)
    mounting = np.eye(4)  # 2 m ahead of the rear axle, 0.9 m to the right, looking right
    mounting[:3, :3] = so3_exp([0.0, 0.0, -np.pi / 2])
    mounting[:3, 3] = (2.0, -0.9, 0.5)
    n, dt = 200, 0.0185
    knots = np.arange(n + 1) * dt
    yaw_rate = 0.3 * np.sin(np.arange(n) * dt)
    vx = 10.0
    true_compliance = 0.0045  # rad per m/s^2, inside the model's stated 0.0053 +- 0.0027
    slip = -true_compliance * vx**2 * yaw_rate  # the rear axle slips outwards in the turn
    twists = np.column_stack([np.full(n, vx), slip, np.zeros((n, 3)), yaw_rate])
    truth = PiecewiseTwistTrajectory(knots, twists)
    times = (knots[:-1] + knots[1:]) / 2
    std_v = 0.01
    noise = [std_v] * 3 + [0.0] * 3
    est = simulate_estimates(truth, times, noise, rng, extrinsics=mounting)
    doppler = [
        EgoMotion(e.time_s, e.velocity_mps, np.zeros(3), np.diag([std_v**2] * 3 + [UNOBSERVED_VARIANCE] * 3), 30, True)
        for e in est
    ]
    vehicle = VehicleModel()
    car = StepBuilder(mounting, FusionConfig(vehicle=vehicle))
    free = StepBuilder(mounting, FusionConfig())
    car_steps = [car.push(e, t - dt / 2, t + dt / 2) for e, t in zip(doppler, times)]
    car_wz = np.array([s.twist[5] for s in car_steps])
    car_sd = np.array([np.sqrt(s.covariance[5, 5]) for s in car_steps])
    free_wz = np.array([free.push(e, t - dt / 2, t + dt / 2).twist[5] for e, t in zip(doppler, times)])
    # The lever arm's 2 m less the slip's D0 vx^2 = 0.53 m: the radar's lateral velocity
    # gives wz to about std_v / 1.47 m plus the compliance's error (0.0008 vx^2 wz / 1.47 m);
    # the claimed standard deviation covers both.
    err = car_wz - yaw_rate
    assert np.sqrt(np.mean(err**2)) < 0.03
    assert np.mean((err / car_sd) ** 2) < 2.0  # honest: within its claim
    assert np.sqrt(np.mean((free_wz - yaw_rate) ** 2)) > 0.1  # the free body does not know it
    # With the compliance known, the error is the radar noise over the 1.55 m: 4 sigma.
    exact = StepBuilder(mounting, FusionConfig(vehicle=VehicleModel(slip_compliance_rad_per_mps2=true_compliance)))
    exact_wz = np.array([exact.push(e, t - dt / 2, t + dt / 2).twist[5] for e, t in zip(doppler, times)])
    assert np.sqrt(np.mean((exact_wz - yaw_rate) ** 2)) < 4 * std_v / (2.0 - true_compliance * vx**2)
    kw = dict(extrinsics=mounting, initial_pose=truth.poses(np.array([0.0]))[0])
    bounds = np.append(times - dt / 2, times[-1] + dt / 2)
    true_poses = truth.poses(bounds)
    with_car = fuse(doppler, "dead-reckoning", config=FusionConfig(vehicle=vehicle), **kw)
    err_car = pose_errors(with_car, true_poses)[0]
    err_free = pose_errors(fuse(doppler, "dead-reckoning", **kw), true_poses)[0]
    # The end position is within its own claimed uncertainty (the compliance's error turns
    # the heading by about 0.03 rad over the drive), and the free body, integrating a zero
    # yaw rate, is several times further off.
    assert err_car[-1] < 4 * np.sqrt(np.trace(with_car.covariances[-1][:3, :3]))
    assert err_car[-1] < 0.25 * err_free[-1]


@pytest.mark.parametrize("vx", [-5.0, 10.0, 18.0, 20.0, 22.0, 26.0])
def test_a_doppler_only_yaw_rate_is_honest_where_the_slip_hides_it(vx):
    """Near D0 vx^2 = L (2 m ahead of the axle: about 19 m/s) the radar's lateral velocity
    vy + L wz and the slip statement vy + D0 vx^2 wz are nearly parallel and the yaw rate is
    barely observed; the car slips with 0.0045 rad per m/s^2 (the model says 0.0053 +- 0.0027).
    Noiseless radar velocities, so the error is the model's alone: within 1.5 of its claimed
    standard deviations at every speed, also reversing (a first fusion without the D0 coupling
    claimed 0.06 +- 0.06 rad/s at 22 m/s for a true 0.2)."""
    from radar_odom.fusion.base import StepBuilder
    from radar_odom.motion import so3_exp

    mounting = np.eye(4)
    mounting[:3, :3] = so3_exp([0.0, 0.0, -np.pi / 2])
    mounting[:3, 3] = (2.0, -0.9, 0.5)
    builder = StepBuilder(mounting, FusionConfig(vehicle=VehicleModel()))
    for wz in (-0.2, 0.05, 0.2):
        body = np.array([vx, -0.0045 * vx * abs(vx) * wz, 0.0, 0.0, 0.0, wz])
        radar = np.linalg.inv(adjoint(mounting)) @ body
        estimate = EgoMotion(0.0, radar[:3], np.zeros(3), np.diag([1e-6] * 3 + [UNOBSERVED_VARIANCE] * 3), 30, True)
        step = builder.push(estimate, -0.01, 0.01)
        z = (step.twist[5] - wz) / np.sqrt(step.covariance[5, 5])
        assert abs(z) < 1.5, (vx, wz, step.twist[5], np.sqrt(step.covariance[5, 5]))
        assert np.sign(step.twist[5]) == np.sign(wz) or np.sqrt(step.covariance[5, 5]) > abs(wz)


@pytest.mark.parametrize("backend", ["dead-reckoning", "ekf", "gtsam-batch", "gtsam-isam2"])
def test_a_valid_estimate_whose_covariance_is_not_one_gets_a_clear_error(drive, backend):
    truth_poses, estimates = drive
    bad = list(estimates[:20])
    cov = np.diag([0.01, 0.01, -0.01, 1e-4, 1e-4, 1e-4])  # a negative variance
    e = bad[7]
    bad[7] = EgoMotion(e.time_s, e.velocity_mps, e.angular_velocity_radps, cov, e.n_detections, True)
    with pytest.raises(DataFormatError, match="not positive semi-definite"):
        fuse(bad, backend, extrinsics=SCENARIO_EXTRINSICS)
    asym = np.eye(6) * 1e-4
    asym[0, 1] = 1e-3
    bad[7] = EgoMotion(e.time_s, e.velocity_mps, e.angular_velocity_radps, asym, e.n_detections, True)
    with pytest.raises(DataFormatError, match="not symmetric"):
        RadarOdometry(_Replay([]), "ekf" if backend == "gtsam-batch" else backend).register_estimate(bad[7], PERIOD_S)


def test_a_valid_estimate_with_non_finite_numbers_gets_a_clear_error(drive):
    truth_poses, estimates = drive
    e = estimates[3]
    nan_twist = EgoMotion(e.time_s, [np.nan, 1.0, 0.0], e.angular_velocity_radps, e.covariance, 5, True)
    inf_cov = EgoMotion(e.time_s, e.velocity_mps, e.angular_velocity_radps, np.diag([np.inf] + [1e-4] * 5), 5, True)
    zero_cov = EgoMotion(e.time_s, e.velocity_mps, e.angular_velocity_radps, np.zeros((6, 6)), 5, True)
    for bad, match in ((nan_twist, "non-finite"), (inf_cov, "non-finite"), (zero_cov, "zero covariance")):
        with pytest.raises(DataFormatError, match=match):
            fuse(list(estimates[:3]) + [bad] + list(estimates[4:10]), "dead-reckoning")

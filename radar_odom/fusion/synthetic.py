"""Synthetic drives and radar ego-motion estimates for testing and benchmarking fusion."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.egomotion.base import EgoMotion
from radar_odom.errors import ConfigError
from radar_odom.fusion.base import adjoint, as_pose, interval_bounds
from radar_odom.motion import PiecewiseTwistTrajectory, se3_exp, se3_log

if TYPE_CHECKING:
    from radar_odom.fusion.imu import ImuMeasurements

__all__ = ["smooth_drive", "simulate_estimates", "seeded_drive", "DEFAULT_RADAR_STD"]

DEFAULT_RADAR_STD = np.array([0.05, 0.05, 0.05, 0.01, 0.01, 0.01])
"""(6,) typical per-update radar twist noise (v [m/s], omega [rad/s])."""


def smooth_drive(
    n_updates: int, rate_hz: float = 54.0, substeps: int = 1, pose0: ArrayLike | None = None
) -> tuple[PiecewiseTwistTrajectory, NDArray[np.float64]]:
    """A car-like body drive with smoothly varying twist, sampled as piecewise-constant twists.

    Parameters
    ----------
    n_updates : number of radar updates.
    rate_hz : radar update rate [Hz].
    substeps : constant-twist segments per radar update (finer segments for IMU simulation).
    pose0 : (4, 4) body pose at the first boundary.

    Returns
    -------
    truth : PiecewiseTwistTrajectory of the body, starting at the first boundary ``tau_0 = 0``.
    estimate_times_s : (n_updates,) times of the radar estimates (update midpoints) [s].

    Raises
    ------
    ConfigError
        If ``n_updates < 2``, ``rate_hz <= 0``, ``substeps < 1`` or ``pose0`` is not a rigid
        transform.
    """
    if n_updates < 2 or rate_hz <= 0 or substeps < 1:
        raise ConfigError(f"smooth_drive: expected n_updates >= 2, rate_hz > 0, substeps >= 1, got {n_updates}, {rate_hz}, {substeps}")
    dt = 1.0 / rate_hz
    knots = np.arange(n_updates * substeps + 1) * dt / substeps
    t = (knots[:-1] + knots[1:]) / 2
    twists = np.column_stack(
        [
            8.0 + 2.0 * np.sin(0.5 * t),
            np.zeros_like(t),  # a car's body (rear axle) does not slide sideways
            np.zeros_like(t),
            0.02 * np.sin(0.9 * t),
            0.03 * np.cos(0.6 * t),
            0.25 * np.sin(0.4 * t + 0.3),
        ]
    )
    truth = PiecewiseTwistTrajectory(knots, twists, as_pose("pose0", pose0))
    return truth, (np.arange(n_updates) + 0.5) * dt


def simulate_estimates(
    truth: PiecewiseTwistTrajectory,
    estimate_times_s: ArrayLike,
    noise_std: ArrayLike,
    rng: np.random.Generator,
    extrinsics: ArrayLike | None = None,
    invalid: Sequence[int] = (),
    outliers: Sequence[int] = (),
    outlier_scale: float = 30.0,
) -> list[EgoMotion]:
    """Radar ego-motion estimates along a body trajectory, in the radar frame.

    The true twist of update ``k`` is the effective twist ``Log(T_k^-1 T_{k+1}) / dt`` between
    the boundary poses, so that integrating noiseless estimates reproduces the truth exactly.

    Parameters
    ----------
    truth : body trajectory.
    estimate_times_s : (N,) estimate times; the boundaries follow :func:`interval_bounds`.
    noise_std : (6,) white noise standard deviation of (v, omega) in the radar frame; the
        reported covariance is ``diag(noise_std^2)`` (floored at 1e-6^2).
    rng : seeded generator.
    extrinsics : (4, 4) radar pose in the body frame ``T_br``; identity when None.
    invalid : indices of updates reported invalid.
    outliers : indices whose noise is ``outlier_scale`` times larger than reported.
    outlier_scale : factor on the noise of the ``outliers``.

    Returns
    -------
    list of EgoMotion
        One per time, radar-frame twist [m/s, rad/s] with covariance ``diag(noise_std^2)``;
        method ``"synthetic"``.

    Raises
    ------
    ConfigError
        If ``noise_std`` is not 6 non-negative values or ``extrinsics`` is not a rigid transform.
    DataFormatError
        If the times are not at least two, finite and strictly increasing.
    """
    times = np.asarray(estimate_times_s, dtype=np.float64)
    std = np.asarray(noise_std, dtype=np.float64)
    if std.shape != (6,) or np.any(std < 0):
        raise ConfigError(f"simulate_estimates: noise_std must be 6 non-negative values, got {std!r}")
    bounds = interval_bounds(times)
    t_br = as_pose("extrinsics", extrinsics)
    to_radar = adjoint(np.linalg.inv(t_br))
    poses = truth.poses(bounds)
    cov = np.diag(np.maximum(std, 1e-6) ** 2)
    out = []
    bad, wild = set(int(i) for i in invalid), set(int(i) for i in outliers)
    for k, t in enumerate(times):
        if k in bad:
            out.append(EgoMotion.invalid(float(t), 0, "simulated invalid update", "synthetic"))
            continue
        body = se3_log(np.linalg.inv(poses[k]) @ poses[k + 1]) / (bounds[k + 1] - bounds[k])
        noise = rng.standard_normal(6) * std * (outlier_scale if k in wild else 1.0)
        xi = to_radar @ body + noise
        out.append(EgoMotion(float(t), xi[:3], xi[3:], cov, 100, True, "synthetic"))
    return out


SCENARIO_UPDATES = 300
"""Updates of the seeded test drive (:func:`seeded_drive`)."""
SCENARIO_RATE_HZ = 50.0
"""Radar update rate of the seeded test drive [Hz]."""
SCENARIO_IMU_RATE_HZ = 200.0
"""IMU rate of the seeded test drive [Hz]."""
SCENARIO_EXTRINSICS = se3_exp([1.5, -0.6, 0.4, 0.0, 0.05, 0.4])
"""Radar pose in the body of the seeded test drive: 1.5 m ahead, 0.6 m right, 0.4 m up, turned 0.4 rad."""
SCENARIO_IMU_BIAS = (0.02, -0.01, 0.01, 2e-4, -1e-4, 1e-4)
"""Initial accelerometer [m/s^2] and gyroscope [rad/s] biases of the seeded test drive's IMU."""


def seeded_drive() -> tuple[PiecewiseTwistTrajectory, NDArray[np.float64], NDArray[np.float64], "ImuMeasurements"]:
    """The drive that the fusion tests and ``evaluation/fusion_accuracy.py`` share.

    300 updates at 50 Hz of :func:`smooth_drive` (4 twist changes per update), its
    ground-truth body poses at the update boundaries, and a 200 Hz IMU with the biases
    :data:`SCENARIO_IMU_BIAS` (seed 2). The radar is mounted as :data:`SCENARIO_EXTRINSICS`.

    Returns
    -------
    truth : PiecewiseTwistTrajectory
        The body's ground truth.
    times_s : (300,) array
        Estimate times [s].
    truth_poses : (301, 4, 4) array
        True body-to-world poses at the update boundaries.
    imu : ImuMeasurements
        The simulated 200 Hz IMU.
    """
    from radar_odom.fusion.imu import simulate_imu

    truth, times = smooth_drive(SCENARIO_UPDATES, SCENARIO_RATE_HZ, substeps=4)
    bounds = interval_bounds(times)
    imu = simulate_imu(
        truth, SCENARIO_IMU_RATE_HZ, 0.0, bounds[-1], np.random.default_rng(2), initial_bias=list(SCENARIO_IMU_BIAS)
    )
    return truth, times, truth.poses(bounds), imu

"""Accuracy of each fusion back end on the seeded synthetic drive of the fusion tests.

300 updates at 50 Hz of noisy radar twists (default noise of
:mod:`radar_odom.fusion.synthetic`, seed 1), radar mounted 1.5 m ahead, 0.6 m right,
0.4 m up and turned 0.4 rad; a 200 Hz IMU with biases (seed 2) for ``gtsam-imu``.

    python evaluation/fusion_accuracy.py

Writes ``evaluation/results/fusion_accuracy.md`` and prints the same table.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, write_result  # noqa: E402

N_STEPS, RATE_HZ, IMU_RATE_HZ = 300, 50.0, 200.0
IMU_BIAS = [0.02, -0.01, 0.01, 2e-4, -1e-4, 1e-4]


def main() -> None:
    from radar_odom.fusion import fuse, pose_errors, simulate_imu
    from radar_odom.fusion.base import interval_bounds
    from radar_odom.fusion.synthetic import DEFAULT_RADAR_STD, simulate_estimates, smooth_drive
    from radar_odom.motion import se3_exp

    extrinsics = se3_exp([1.5, -0.6, 0.4, 0.0, 0.05, 0.4])
    truth, times = smooth_drive(N_STEPS, RATE_HZ, substeps=4)
    bounds = interval_bounds(times)
    imu = simulate_imu(truth, IMU_RATE_HZ, 0.0, bounds[-1], np.random.default_rng(2), initial_bias=IMU_BIAS)
    truth_poses = truth.poses(bounds)
    estimates = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(1), extrinsics=extrinsics)
    rows = ["| back end | position RMS [m] | final position error [m] | rotation RMS [deg] |", "|---|---:|---:|---:|"]
    for name in ("dead-reckoning", "ekf", "gtsam-batch", "gtsam-isam2", "gtsam-imu"):
        traj = fuse(estimates, name, extrinsics=extrinsics, imu=imu if name == "gtsam-imu" else None)
        pos, rot = pose_errors(traj, truth_poses)
        rows.append(
            f"| {name} | {np.sqrt(np.mean(pos**2)):.4f} | {pos[-1]:.4f} | {np.degrees(np.sqrt(np.mean(rot**2))):.3f} |"
        )
        print(rows[-1], flush=True)
    text = "\n".join(
        [
            f"`python evaluation/fusion_accuracy.py` on {machine()}: {N_STEPS} updates at {RATE_HZ:g} Hz, "
            f"seeds 1 (twists) and 2 (IMU).",
            "",
            *rows,
            "",
        ]
    )
    write_result("fusion_accuracy.md", text)


if __name__ == "__main__":
    main()

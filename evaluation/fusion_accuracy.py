"""Accuracy of each fusion back end on the seeded synthetic drive of the fusion tests.

:func:`radar_odom.fusion.synthetic.seeded_drive` (300 updates at 50 Hz, radar mounted
1.5 m ahead, 0.6 m right, 0.4 m up and turned 0.4 rad, a 200 Hz IMU with biases) with noisy
radar twists (default noise, seed 1).

    python evaluation/fusion_accuracy.py

Writes ``evaluation/results/fusion_accuracy.md`` and prints the same table.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, write_result  # noqa: E402

def main() -> None:
    from radar_odom.fusion import fuse, pose_errors
    from radar_odom.fusion.synthetic import (
        DEFAULT_RADAR_STD,
        SCENARIO_EXTRINSICS,
        SCENARIO_RATE_HZ,
        SCENARIO_UPDATES,
        seeded_drive,
        simulate_estimates,
    )

    extrinsics = SCENARIO_EXTRINSICS
    truth, times, truth_poses, imu = seeded_drive()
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
            f"`python evaluation/fusion_accuracy.py` on {machine()}: {SCENARIO_UPDATES} updates at "
            f"{SCENARIO_RATE_HZ:g} Hz, "
            f"seeds 1 (twists) and 2 (IMU).",
            "",
            *rows,
            "",
        ]
    )
    write_result("fusion_accuracy.md", text)


if __name__ == "__main__":
    main()

"""Accuracy of each fusion back end on the seeded synthetic drive of the fusion tests.

:func:`radar_odom.fusion.synthetic.seeded_drive` (300 updates at 50 Hz, radar mounted
1.5 m ahead, 0.6 m right, 0.4 m up and turned 0.4 rad, a 200 Hz IMU with biases) with noisy
radar twists (default noise, seed 1).

    python evaluation/fusion_accuracy.py

Writes ``evaluation/results/fusion_accuracy.md`` and prints the same tables: one drive (seed 1)
and the ensemble of 20 seeded drives that the pose NEES needs (one drive's NEES is one draw).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, write_result  # noqa: E402

ENSEMBLE = 20
"""Seeded drives of the consistency table."""
BACKENDS = ("dead-reckoning", "ekf", "ekf-imu", "gtsam-batch", "gtsam-isam2", "gtsam-imu")


def main() -> None:
    from radar_odom.fusion import backend_class, fuse_modes, pose_errors
    from radar_odom.fusion.synthetic import (
        DEFAULT_RADAR_STD,
        SCENARIO_EXTRINSICS,
        SCENARIO_RATE_HZ,
        SCENARIO_UPDATES,
        seeded_drive,
        simulate_estimates,
    )
    from radar_odom.metrics import pose_nees

    from radar_odom.fusion.base import interval_bounds
    from radar_odom.fusion.imu import ImuErrors, simulate_imu

    extrinsics = SCENARIO_EXTRINSICS
    truth, times, truth_poses, _ = seeded_drive()
    # The drive's IMU with realistic calibration errors (biases drawn from the prior, scale
    # factors, misalignment, a 5 ms radar-IMU offset), seed 2.
    imu = simulate_imu(truth, 200.0, 0.0, interval_bounds(times)[-1], np.random.default_rng(2), errors=ImuErrors())
    estimates = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(1), extrinsics=extrinsics)
    rows = [
        "| back end | mode | position RMS [m] | final position error [m] | rotation RMS [deg] | pose NEES (6 dof) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for name in BACKENDS:
        imu_arg = imu if backend_class(name).needs_imu else None
        for mode, traj in fuse_modes(estimates, name, extrinsics=extrinsics, initial_pose=truth_poses[0], imu=imu_arg).items():
            pos, rot = pose_errors(traj, truth_poses)
            nees = f"{pose_nees(traj, truth_poses):.2f}" if traj.covariances is not None else "-"
            rows.append(
                f"| {name} | {mode} | {np.sqrt(np.mean(pos**2)):.4f} | {pos[-1]:.4f} | "
                f"{np.degrees(np.sqrt(np.mean(rot**2))):.3f} | {nees} |"
            )
            print(rows[-1], flush=True)
    # Consistency is a property of the ensemble: the NEES of one drive is one draw of a sum of
    # strongly correlated terms. Mean over seeded drives (radar noise and IMU, errors included).
    nees: dict[tuple[str, str], list[float]] = {}
    pos_rms: dict[tuple[str, str], list[float]] = {}
    bounds = interval_bounds(times)
    for seed in range(ENSEMBLE):
        rng = np.random.default_rng(1000 + seed)
        imu_k = simulate_imu(truth, 200.0, 0.0, bounds[-1], rng, errors=ImuErrors())
        est_k = simulate_estimates(truth, times, DEFAULT_RADAR_STD, rng, extrinsics=extrinsics)
        for name in BACKENDS:
            imu_arg = imu_k if backend_class(name).needs_imu else None
            for mode, traj in fuse_modes(est_k, name, extrinsics=extrinsics, initial_pose=truth_poses[0], imu=imu_arg).items():
                if traj.covariances is not None:
                    nees.setdefault((name, mode), []).append(pose_nees(traj, truth_poses))
                pos_rms.setdefault((name, mode), []).append(float(np.sqrt(np.mean(pose_errors(traj, truth_poses)[0] ** 2))))
    ens = [
        f"Over {ENSEMBLE} seeded drives (seeds 1000-{1000 + ENSEMBLE - 1}: radar noise and a realistic IMU each):",
        "",
        "| back end | mode | median position RMS [m] | pose NEES, mean over drives (6 dof: 3-12 is within a factor 2) "
        "| NEES of single drives, 10-90 % |",
        "|---|---|---:|---:|---|",
    ]
    for key, values in pos_rms.items():
        v = np.array(nees.get(key, [np.nan]))
        ens.append(
            f"| {key[0]} | {key[1]} | {np.median(values):.4f} | {np.mean(v):.2f} | "
            f"{np.percentile(v, 10):.1f}-{np.percentile(v, 90):.1f} |"
        )
    rows += ["", *ens]
    text = "\n".join(
        [
            f"`python evaluation/fusion_accuracy.py` on {machine()}: {SCENARIO_UPDATES} updates at "
            f"{SCENARIO_RATE_HZ:g} Hz, "
            f"seeds 1 (twists) and 2 (IMU, realistic calibration errors: {json.dumps(imu.simulated.to_dict())}).",
            "",
            *rows,
            "",
        ]
    )
    write_result("fusion_accuracy.md", text)


if __name__ == "__main__":
    main()

"""What each step of the estimator is worth: case-A trials with one correction switched off.

The same seeded frames (the Monte Carlo case A draws, SNR 20 dB) go through the default
estimator and through variants that each undo one of its departures from the paper's
Algorithm 2, then through the paper's pipeline as written (``yuan-paper``).

    python evaluation/ablation_estimator.py [--trials 30] [--seed 0]

Writes ``evaluation/results/ablation_estimator.md`` and prints the same table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, write_result  # noqa: E402

VARIANTS: list[tuple[str, dict]] = [
    ("default (`yuan`)", {}),
    ("no window (paper: none)", {"window": "none"}),
    ("detection on the first group (paper), not the long group", {"span_detection": False}),
    ("no line-of-sight compensation of the long group (M74)", {"line_of_sight_compensation": False}),
    ("no range-migration weights (M75)", {"range_migration_compensation": False}),
    ("with leakage weights (M76; off by default)", {"leakage_weighting": True}),
    ("Eq. 24 angle cost (phase pinned to element 0)", {"angle_cost": "eq24"}),
    ("no carrier (residual video phase) correction", {"carrier_correction": False}),
    ("no phase-centre correction", {"phase_centre_correction": False}),
    ("no time alignment (directions of u0 only)", {"time_alignment": False}),
    ("no beam-fit gate", {"max_fit_loss": None}),
    ("Kabsch rotation (paper)", {"rotation": "kabsch"}),
    ("pattern-search solvers (`yuan-pattern-search`)", {"solver": "pattern-search", "angle_cost": "eq24"}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from radar_odom.egomotion.yuan import YuanEstimator, YuanPaperEstimator
    from radar_odom.montecarlo import CASES, TrialSpec, simulate_trial
    from radar_odom.radar import RadarConfig

    point = CASES["A"].points[0]
    frames = [
        simulate_trial(TrialSpec(args.seed, 0, trial, point, RadarConfig(), ("yuan",)))
        for trial in range(args.trials)
    ]

    rows = [
        "| variant | vx | vy | vz [mm/s] | wx | wy | wz [rad/s] | valid |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    estimators = [(name, YuanEstimator(**opts)) for name, opts in VARIANTS]
    estimators.append(("the paper as written (`yuan-paper`)", YuanPaperEstimator()))
    for name, est in estimators:
        errors, valid = [], 0
        for frame, motion in frames:
            r = est.process_frame(frame)
            if r.valid:
                valid += 1
                errors.append(np.r_[r.velocity_mps - motion.velocity_mps, r.angular_velocity_radps - motion.angular_velocity_radps])
        e = np.abs(np.array(errors))
        mean = e.mean(axis=0) if len(e) else np.full(6, np.nan)
        rows.append(
            f"| {name} | " + " | ".join(f"{1e3 * x:.2f}" for x in mean[:3]) + " | "
            + " | ".join(f"{x:.4f}" for x in mean[3:]) + f" | {valid}/{len(frames)} |"
        )
        print(rows[-1], flush=True)
    text = "\n".join(
        [
            f"`python evaluation/ablation_estimator.py --trials {args.trials} --seed {args.seed}` "
            f"(case A draws of the Monte Carlo harness, trials 0-{args.trials - 1}) on {machine()}.",
            "Mean absolute error over the valid trials.",
            "",
            *rows,
            "",
        ]
    )
    write_result("ablation_estimator.md", text)


if __name__ == "__main__":
    main()

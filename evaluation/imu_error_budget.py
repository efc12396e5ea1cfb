"""What each calibration error of the simulated IMU costs the IMU back ends, on a stored run.

    python evaluation/imu_error_budget.py [RUN_DIR] [--rows scene:method ...] [--workers W] [--imu-seeds N]

For each row (default: every scene and method of the run with at least 90 % valid frames)
the run's own estimates (``estimates/<scene>__<method>.json``) are fused again with the main
job's settings and an IMU that has none of the calibration errors of
:class:`~radar_odom.fusion.imu.ImuErrors`, one at a time (initial biases, scale factors,
misalignment, time offset) and all of them (the main job's IMU). Each cell is the
SE(3)-aligned ATE over dead reckoning's: what the back end would reach with a perfectly
calibrated IMU, and what each unestimated error takes away. ``--imu-seeds N`` adds rows with
the main job's IMU drawn from N other seeds: how much one drive's ratio owes to its draw.

Writes ``evaluation/results/fusion/imu_error_budget.md`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from radar_odom.evaluate import EvaluationConfig, _imu
from radar_odom.fusion.api import run_backend
from radar_odom.fusion.base import make_steps
from radar_odom.fusion.imu import ImuErrors
from radar_odom.atomic import write_text_atomic
from radar_odom.metrics import evo_ape

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _scenes import scene_source, stored_method  # noqa: E402

HERE = Path(__file__).resolve().parent
STORED = HERE / "results" / "evaluate" / "default"
OUT = HERE / "results" / "fusion"
BACKENDS = ("ekf-imu", "gtsam-imu")


def error_cases() -> list[tuple[str, ImuErrors]]:
    """(label, errors): none, each error alone at the main job's magnitude, all."""
    full, none = ImuErrors(), ImuErrors.none()
    return [
        ("none", none),
        ("initial biases", replace(none, initial_bias=True)),
        (f"scale {full.scale_factor_std:g}", replace(none, scale_factor_std=full.scale_factor_std)),
        (f"misalignment {full.misalignment_std_rad:g} rad", replace(none, misalignment_std_rad=full.misalignment_std_rad)),
        (f"time offset {full.time_offset_s * 1e3:g} ms", replace(none, time_offset_s=full.time_offset_s)),
        ("all (main job)", full),
    ]


def budget_lines(job: tuple[Path, str, str, str, int, int]) -> list[str]:
    """The table lines of one scene and method: every error case, every back end with an IMU,
    then the main job's IMU drawn with ``imu_seeds`` other seeds."""
    run, source, scene, method, seed, imu_seeds = job
    config = EvaluationConfig()
    cfg = config.fusion_config
    estimates, drive, bounds, truth = stored_method(run, source, scene, method, config)
    steps = make_steps(estimates, drive.config.mounting.pose, cfg)
    dr_ate = evo_ape(run_backend(steps, "dead-reckoning", initial_pose=truth.poses[0], config=cfg)["online"], truth, align=True)
    lines = []
    cases = [(label, errors, seed) for label, errors in error_cases()]
    cases += [(f"all, IMU seed {seed + i}", ImuErrors(), seed + i) for i in range(1, imu_seeds + 1)]
    for label, errors, imu_seed in cases:
        imu = _imu(drive, bounds[0], bounds[-1], config.imu_rate_hz, imu_seed, scene, errors=errors)
        # The back ends are told the main job's error magnitudes whatever the IMU has.
        imu = replace(imu, noise=ImuErrors().stated(imu.noise))
        cells = []
        for backend in BACKENDS:
            for mode, traj in run_backend(steps, backend, initial_pose=truth.poses[0], imu=imu, config=cfg).items():
                cells.append(f"{evo_ape(traj, truth, align=True) / dr_ate:.3f}")
        lines.append(f"| {scene} | {method} | {label} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    from radar_odom.executor import make_executor

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", nargs="?", type=Path, default=STORED)
    p.add_argument("--rows", nargs="*", default=None, help="scene:method pairs (default: every checked row)")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument(
        "--imu-seeds", type=int, default=0,
        help="also fuse with the main job's IMU drawn from this many other seeds (the spread of one drive's ratio)",
    )
    args = p.parse_args()
    run = args.run.resolve()
    rows = json.loads((run / "results.json").read_text())
    settings = json.loads((run / "settings.json").read_text())
    sources = {s["label"]: scene_source(s["scene"]) for s in settings["scenes"]}
    seed = settings["command_equivalent"]["seed"]
    wanted = None if args.rows is None else {tuple(r.split(":", 1)) for r in args.rows}
    name = run.relative_to(HERE.parent) if run.is_relative_to(HERE.parent) else run
    cols = [f"{b} {m}" for b in BACKENDS for m in (("online",) if b == "ekf-imu" else ("online", "smoothed"))]
    lines = [
        "# IMU error budget",
        "",
        f"`python evaluation/imu_error_budget.py {name}"
        + (f" --rows {' '.join(args.rows)}" if args.rows else "")
        + (f" --imu-seeds {args.imu_seeds}" if args.imu_seeds else "")
        + f"` (seed {seed}). SE(3)-aligned ATE over dead",
        "reckoning's with an IMU that has only the named calibration error (white noise and bias",
        "random walk always; the back ends' noise model states every error of the main job's IMU).",
        "",
        "| scene | method | IMU errors | " + " | ".join(cols) + " |",
        "|" + "---|" * (3 + len(cols)),
    ]
    jobs = [
        (run, sources[r["scene"]], r["scene"], r["method"], seed, args.imu_seeds)
        for r in rows
        if r["fusion"] == "dead-reckoning"
        and (wanted is None or (r["scene"], r["method"]) in wanted)
        and r["valid_frames"] >= 0.9 * r["frames"] and r["ate_m"] is not None
    ]
    with make_executor(args.workers, None) as executor:
        for block in executor.map(budget_lines, jobs, progress=True, desc="scene and method"):
            lines += block
    text = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    out = args.out / ("imu_error_budget.md" if run == STORED.resolve() else f"imu_error_budget_{run.name}.md")
    write_text_atomic(out, text)
    print(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

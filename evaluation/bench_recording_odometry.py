"""Speed and memory of `radar-odom odometry` on a whole RadarScenes sequence, one core.

Each repeat runs the command's function (:func:`radar_odom.recording_odometry.run_odometry`,
figures on) in a fresh single-threaded child process, so that its peak resident memory is
its own; the table gives the medians over the repeats. Needs the sequence: set
``RADARSCENES_DIR`` to the folder holding ``sequence_105`` (or pass ``--sequence``).

    RADARSCENES_DIR=... python evaluation/bench_recording_odometry.py [--repeats 3]

Writes ``evaluation/results/bench_recording_odometry.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _bench import machine, peak_rss_mib, run_child, write_result  # noqa: E402
from _scenes import scene_source  # noqa: E402


def _child(sequence: str) -> None:
    from radar_odom.datasets import open_dataset
    from radar_odom.recording_odometry import run_odometry

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        res = run_odometry(open_dataset(sequence), Path(tmp) / "run", figures=True)
        wall = time.perf_counter() - start
    m = res["metrics"]
    print(json.dumps({
        "wall_s": wall, "span_s": res["span_s"], "scans": res["scans"], "peak_mib": peak_rss_mib(),
        "drift_percent": m["drift_percent"], "yaw_rate_rmse_radps": m["yaw_rate_rmse_radps"],
    }))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--sequence", default=None, help="a sequence folder (default: RADARSCENES_DIR/sequence_105)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("args", nargs="*", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        _child(a.args[0])
        return
    sequence = a.sequence or scene_source("sequence_105")
    runs = [run_child(__file__, [sequence]) for _ in range(a.repeats)]
    med = lambda key: sorted(r[key] for r in runs)[len(runs) // 2]  # noqa: E731
    text = (
        "# `radar-odom odometry` on a whole RadarScenes sequence, one core\n\n"
        f"Machine: {machine()}. Command: `RADARSCENES_DIR=... python evaluation/bench_recording_odometry.py "
        f"--repeats {a.repeats}` (median of {a.repeats} fresh processes; the machine is shared).\n\n"
        "| sequence | scans | span [s] | wall [s] | real-time factor | peak memory [MiB] | drift [%] | yaw-rate RMSE [rad/s] |\n"
        "|---|---|---|---|---|---|---|---|\n"
        f"| {Path(sequence).name} | {runs[0]['scans']} | {runs[0]['span_s']:.1f} | {med('wall_s'):.1f} | "
        f"{runs[0]['span_s'] / med('wall_s'):.1f} | {med('peak_mib'):.0f} | {runs[0]['drift_percent']:.2f} | "
        f"{runs[0]['yaw_rate_rmse_radps']:.4f} |\n"
    )
    write_result("bench_recording_odometry.md", text)


if __name__ == "__main__":
    main()

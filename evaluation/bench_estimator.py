"""Benchmark: time per frame of the proposed estimator on one core, by stage.

Table-I frames (64 channels x 256 chirps x 512 samples) of the paper's case A with 50 and
500 scatterers; the default (fast) and the pattern-search solver. Each configuration runs in
its own single-threaded process; figures are medians over the repeats (the first call,
which fills caches, is not counted).

    python evaluation/bench_estimator.py [--repeats 15]

Writes ``evaluation/results/bench_estimator.md`` and prints the same table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, run_child, write_result  # noqa: E402

STAGES = ("fft", "cfar", "cells", "angles", "translation", "rotation")


def child(n_targets: int, method: str, repeats: int) -> None:
    import numpy as np

    from radar_odom import draw_case_a, simulate_frame
    from radar_odom.egomotion.base import make_estimator

    draw = draw_case_a(np.random.default_rng(0), n_targets)
    frame = simulate_frame(draw.scatterers, draw.motion, rng=1)
    est = make_estimator(method)
    est.process_frame(frame)  # warm-up: caches of grids and thresholds
    totals, stages = [], {s: [] for s in STAGES}
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = est.process_frame(frame)
        totals.append(time.perf_counter() - t0)
        for s in STAGES:
            stages[s].append(result.diagnostics.get("stage_seconds", {}).get(s, 0.0))
    print(
        json.dumps(
            {
                "median_ms": 1e3 * statistics.median(totals),
                "stages_ms": {s: 1e3 * statistics.median(v) for s, v in stages.items()},
                "cells": result.n_detections,
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("n", nargs="?", type=int, help=argparse.SUPPRESS)
    parser.add_argument("method", nargs="?", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.n, args.method, args.repeats)
        return
    head = "| targets | solver | cells | median ms / frame | " + " | ".join(STAGES) + " |"
    rows = [head, "|" + "---:|" * (4 + len(STAGES))]
    for n in (50, 500):
        for method, label in (("yuan", "fast (default)"), ("yuan-pattern-search", "pattern search")):
            repeats = args.repeats if method == "yuan" else max(3, args.repeats // 3)
            res = run_child(__file__, ["--repeats", str(repeats), str(n), method])
            stage = " | ".join(f"{res['stages_ms'][s]:.1f}" for s in STAGES)
            rows.append(f"| {n} | {label} | {res['cells']} | {res['median_ms']:.1f} | {stage} |")
            print(rows[-1], flush=True)
    text = "\n".join(
        [
            f"`python evaluation/bench_estimator.py --repeats {args.repeats}` on {machine()}.",
            "Stage columns are median milliseconds; `fft` includes the dead-channel and finiteness checks,",
            "`cells` the sub-bin interpolation and channel values of the detected cells.",
            "",
            *rows,
            "",
        ]
    )
    write_result("bench_estimator.md", text)


if __name__ == "__main__":
    main()

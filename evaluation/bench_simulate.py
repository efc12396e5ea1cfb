"""Benchmark: exact simulation of one Table-I frame (64 channels x 256 chirps x 512 samples).

Each scatterer count runs in its own single-threaded process; the figures are the median
wall time per frame over the repeats and the process's peak resident memory.

    python evaluation/bench_simulate.py [--repeats 5] [--counts 50,500,10000]

Writes ``evaluation/results/bench_simulate.md`` and prints the same table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, peak_rss_mib, run_child, write_result  # noqa: E402


def child(n_targets: int, repeats: int) -> None:
    import numpy as np

    from radar_odom import draw_case_a, simulate_frame

    draw = draw_case_a(np.random.default_rng(0), n_targets)
    times = []
    for k in range(repeats):
        t0 = time.perf_counter()
        simulate_frame(draw.scatterers, draw.motion, rng=k)
        times.append(time.perf_counter() - t0)
    print(json.dumps({"median_s": statistics.median(times), "times_s": times, "peak_rss_mib": peak_rss_mib()}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--counts", default="50,500,10000")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("n", nargs="?", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.n, args.repeats)
        return
    rows = ["| scatterers | median s / frame | runs | peak memory (MiB) |", "|---:|---:|---:|---:|"]
    for n in (int(c) for c in args.counts.split(",")):
        repeats = args.repeats if n <= 1000 else max(1, args.repeats // 2)
        res = run_child(__file__, ["--repeats", str(repeats), str(n)])
        rows.append(f"| {n} | {res['median_s']:.2f} | {repeats} | {res['peak_rss_mib']:.0f} |")
        print(rows[-1], flush=True)
    text = "\n".join(
        [f"`python evaluation/bench_simulate.py --repeats {args.repeats}` on {machine()}.", "", *rows, ""]
    )
    write_result("bench_simulate.md", text)


if __name__ == "__main__":
    main()

"""Memory and time of online odometry over a long drive: 10 000 frames through RadarOdometry.

    python evaluation/bench_online.py [--frames 10000] [--backend gtsam-isam2] [--lag 2.0]
    python evaluation/bench_online.py --backend gtsam-imu   (a seeded 200 Hz IMU with the main job's errors)

Synthesises noisy radar twist estimates along a 10 000-update smooth car drive (54 Hz, about
3 minutes; every 50th estimate invalid), feeds them one at a time to
:class:`radar_odom.odometry.RadarOdometry` (fixed-lag iSAM2 by default) on one core, and
reports the resident memory after the first 1 000 frames and at the end (its growth is the
figure of merit: bounded by the lag window, it should stay flat), the median and 99th
percentile time per frame, and the final position error. Writes
``evaluation/results/bench_online.md`` (``bench_online_<backend>.md`` for another back end).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, run_child, write_result  # noqa: E402

RATE_HZ = 54.0
SEED = 0
CHECKPOINT = 1000
IMU_RATE_HZ = 200.0


def rss_mib() -> float:
    """Current resident set size of this process [MiB] (Linux /proc)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    import os

    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def child(frames: int, backend: str, lag_s: float) -> dict:
    from radar_odom.fusion.api import backend_class
    from radar_odom.fusion.imu import ImuErrors, simulate_imu
    from radar_odom.fusion.synthetic import DEFAULT_RADAR_STD, simulate_estimates, smooth_drive
    from radar_odom.fusion.trajectory import pose_errors
    from radar_odom.motion import se3_exp
    from radar_odom.odometry import RadarOdometry

    extrinsics = se3_exp([2.0, -0.9, 0.5, 0.0, 0.0, -np.pi / 2])
    truth, times = smooth_drive(frames, RATE_HZ)
    estimates = simulate_estimates(
        truth, times, DEFAULT_RADAR_STD, np.random.default_rng(SEED), extrinsics=extrinsics,
        invalid=range(25, frames, 50),
    )
    truth_end = truth.poses(np.array([times[-1] + 0.5 / RATE_HZ]))[0]
    imu = None
    if backend_class(backend).needs_imu:  # the main job's IMU (every calibration error), seeded
        imu = simulate_imu(truth, IMU_RATE_HZ, 0.0, times[-1] + 1.0 / RATE_HZ, np.random.default_rng(SEED + 1), errors=ImuErrors())
    del truth
    odo = RadarOdometry(_Replay(), backend, extrinsics=extrinsics, imu=imu, lag_s=lag_s, keep_history=False)
    # Every estimate is made (and kept) before the first frame, so the growth after the
    # checkpoint is the odometry's own: freed inputs would leave room the allocator reuses.
    seconds = np.empty(frames)
    rss_at_checkpoint = None
    last = None
    for k, e in enumerate(estimates):
        t0 = time.perf_counter()
        last = odo.register_estimate(e, 1.0 / RATE_HZ)
        seconds[k] = time.perf_counter() - t0
        if k + 1 == CHECKPOINT:
            rss_at_checkpoint = rss_mib()
    final_error = float(np.linalg.norm(last.pose.pose[:3, 3] - truth_end[:3, 3]))
    return {
        "frames": frames,
        "backend": backend,
        "lag_s": lag_s if getattr(backend_class(backend), "windowed", False) else None,
        "rss_checkpoint_mib": rss_at_checkpoint,
        "rss_end_mib": rss_mib(),
        "median_ms": float(np.median(seconds) * 1e3),
        "p99_ms": float(np.percentile(seconds, 99) * 1e3),
        "final_position_error_m": final_error,
    }


class _Replay:
    """Placeholder estimator: the benchmark feeds estimates, not frames."""

    def process_frame(self, frame):  # pragma: no cover
        raise NotImplementedError


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=10_000)
    p.add_argument("--backend", default="gtsam-isam2")
    p.add_argument("--lag", type=float, default=2.0, help="fixed-lag window [s]")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(args.frames, args.backend, args.lag)))
        return
    r = run_child(__file__, ["--frames", str(args.frames), "--backend", args.backend, "--lag", str(args.lag)])
    growth = r["rss_end_mib"] - r["rss_checkpoint_mib"]
    text = "\n".join(
        [
            "# Online odometry over a long drive",
            "",
            f"`python evaluation/bench_online.py --frames {args.frames} --backend {args.backend} --lag {args.lag}`"
            f" on {machine()}; seed {SEED}.",
            "",
            "| frames | back end | lag s | RSS after 1000 frames MiB | RSS at the end MiB | growth MiB "
            "| median ms/frame | p99 ms/frame | final position error m |",
            "|---|---|---|---|---|---|---|---|---|",
            f"| {r['frames']} | {r['backend']} | {'-' if r['lag_s'] is None else r['lag_s']} | {r['rss_checkpoint_mib']:.1f} | {r['rss_end_mib']:.1f} "
            f"| {growth:.1f} | {r['median_ms']:.2f} | {r['p99_ms']:.2f} | {r['final_position_error_m']:.2f} |",
            "",
        ]
    )
    write_result("bench_online.md" if args.backend == "gtsam-isam2" else f"bench_online_{args.backend}.md", text)


if __name__ == "__main__":
    main()

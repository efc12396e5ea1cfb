"""Memory and time of a long stream of raw frames: simulate, estimate and fuse, frame by frame.

    python evaluation/bench_stream.py [--frames 10000] [--estimator kellner] [--backend gtsam-isam2]

A small radar (64 samples, 64 chirps, a 4 x 4 virtual array; Table I's chirp slope, sample
rate and carrier) drives with a constant twist (11 m/s forward; ``--yaw-rate`` adds a constant
yaw rate, default 0: Kellner's single-radar fit does not observe rotation, so on a turning
drive the position error only measures the unobserved heading); every frame is
simulated exactly on the fly from 40 fresh static scatterers in the radar's field of view
(drawn around the radar's pose at that frame, so the stream never runs out of targets) and
passed to :meth:`radar_odom.odometry.RadarOdometry.register_frame` (estimator, then the
online fusion back end: fixed-lag iSAM2 by default). No frame, estimate or pose is kept, so
the resident memory should stay flat: the benchmark reports it after the first 1 000 frames
and at the end (the growth is the figure of merit), the median and 99th percentile time per
frame of ``register_frame`` and of the simulation, the share of invalid estimates and the
final position error. Runs in a child process on one core; writes
``evaluation/results/bench_stream.md``. ``--frames 200`` is a smoke run (the memory
checkpoint is then at the end).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, run_child, write_result  # noqa: E402

SEED = 0
CHECKPOINT = 1000
"""Frames after which the first resident-memory reading is taken."""
N_SAMPLES = 64
"""ADC samples per chirp (range bin 2.4 m, maximum range 77 m with Table I's slope and rate)."""
N_CHIRPS = 64
"""Chirps per frame (velocity bin 3.0 m/s over 1.28 ms)."""
ARRAY_SIDE = 4
"""Virtual URA of ARRAY_SIDE x ARRAY_SIDE elements."""
N_SCATTERERS = 40
"""Static scatterers simulated per frame."""
VELOCITY_MPS = (0.5, 11.0, 0.2)
"""The radar's constant velocity in its own frame [m/s] (y forward, x boresight of a side radar)."""
RANGE_M = (3.0, 65.0)
"""Range of the scatterers drawn at each frame [m]."""
AZIMUTH_DEG = (-30.0, 30.0)
ELEVATION_DEG = (0.0, 60.0)
RCS_DBSM = (-10.0, 10.0)


def rss_mib() -> float:
    """Current resident set size of this process [MiB] (Linux /proc)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def frames(n: int, rng: np.random.Generator, yaw_rate_radps: float = 0.0):
    """Yield ``n`` raw frames along the constant-twist drive, one at a time (nothing is kept).

    Each frame's scatterers are drawn in the radar's field of view at the frame's start pose
    and placed in the world frame; the same generator gives their phases and the noise.
    """
    from radar_odom import ArrayGeometry, RadarConfig, simulate_frame
    from radar_odom.motion import ConstantTwistMotion
    from radar_odom.scene import Scatterers, amplitude_from_rcs, directions
    from radar_odom.simulate import SimulationConfig

    radar = RadarConfig(n_samples=N_SAMPLES, n_chirps=N_CHIRPS)
    array = ArrayGeometry.ura(ARRAY_SIDE, ARRAY_SIDE, radar=radar)
    motion = ConstantTwistMotion(VELOCITY_MPS, (0.0, 0.0, yaw_rate_radps))
    sim = SimulationConfig(chirp_block=N_CHIRPS)
    for k in range(n):
        t_s = k * radar.frame_period_s
        pose = motion.poses(t_s)[0]
        r = rng.uniform(*RANGE_M, N_SCATTERERS)
        d = directions(np.deg2rad(rng.uniform(*AZIMUTH_DEG, N_SCATTERERS)), np.deg2rad(rng.uniform(*ELEVATION_DEG, N_SCATTERERS)))
        world = (d * r[:, None]) @ pose[:3, :3].T + pose[:3, 3]
        scatterers = Scatterers(world, amplitude_from_rcs(rng.uniform(*RCS_DBSM, N_SCATTERERS), rng))
        yield simulate_frame(scatterers, motion, radar, array, start_time_s=t_s, config=sim, rng=rng)


def child(n_frames: int, estimator: str, backend: str, lag_s: float, yaw_rate_deg_s: float) -> dict:
    from radar_odom.motion import ConstantTwistMotion
    from radar_odom.odometry import RadarOdometry

    odo = RadarOdometry(estimator, backend, lag_s=lag_s, keep_history=False)
    register_s = np.empty(n_frames)
    simulate_s = np.empty(n_frames)
    invalid = 0
    rss_checkpoint = None
    last = None
    yaw_rate_radps = float(np.deg2rad(yaw_rate_deg_s))
    stream = frames(n_frames, np.random.default_rng(SEED), yaw_rate_radps)
    for k in range(n_frames):
        t0 = time.perf_counter()
        frame = next(stream)
        t1 = time.perf_counter()
        last = odo.register_frame(frame)
        register_s[k] = time.perf_counter() - t1
        simulate_s[k] = t1 - t0
        invalid += not last.estimate.valid
        del frame
        if k + 1 == min(CHECKPOINT, n_frames):
            rss_checkpoint = rss_mib()
    # The body frame is the radar frame here (no extrinsics): compare with the radar's pose.
    truth = ConstantTwistMotion(VELOCITY_MPS, (0.0, 0.0, yaw_rate_radps)).poses(last.time_s)[0]
    return {
        "frames": n_frames,
        "estimator": estimator,
        "backend": backend,
        "lag_s": lag_s,
        "yaw_rate_deg_s": yaw_rate_deg_s,
        "checkpoint": min(CHECKPOINT, n_frames),
        "rss_checkpoint_mib": rss_checkpoint,
        "rss_end_mib": rss_mib(),
        "median_ms": float(np.median(register_s) * 1e3),
        "p99_ms": float(np.percentile(register_s, 99) * 1e3),
        "simulate_median_ms": float(np.median(simulate_s) * 1e3),
        "invalid_share": invalid / n_frames,
        "final_position_error_m": float(np.linalg.norm(last.pose.pose[:3, 3] - truth[:3, 3])),
        "distance_m": float(np.linalg.norm(VELOCITY_MPS) * last.time_s),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=10_000, help="frames of the stream (default 10000; 200: smoke run)")
    p.add_argument("--estimator", default="kellner", help="registered estimator (default kellner)")
    p.add_argument("--backend", default="gtsam-isam2", help="online fusion back end: gtsam-isam2 (default) or ekf")
    p.add_argument("--lag", type=float, default=2.0, help="fixed-lag window of gtsam-isam2 [s]")
    p.add_argument("--yaw-rate", type=float, default=0.0, help="constant yaw rate of the drive [deg/s] (default 0)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.frames < 2:
        p.error(f"--frames: expected at least 2, got {args.frames}")
    if args.child:
        print(json.dumps(child(args.frames, args.estimator, args.backend, args.lag, args.yaw_rate)))
        return
    cmd = ["--frames", str(args.frames), "--estimator", args.estimator, "--backend", args.backend]
    cmd += ["--lag", str(args.lag), "--yaw-rate", str(args.yaw_rate)]
    t0 = time.perf_counter()
    r = run_child(__file__, cmd)
    wall_s = time.perf_counter() - t0
    growth = r["rss_end_mib"] - r["rss_checkpoint_mib"]
    text = "\n".join(
        [
            "# A long stream of raw frames through RadarOdometry",
            "",
            f"`python evaluation/bench_stream.py {' '.join(cmd)}` on {machine()}; seed {SEED}; "
            f"wall time {wall_s:.0f} s.",
            "",
            f"Radar: {N_SAMPLES} samples x {N_CHIRPS} chirps, {ARRAY_SIDE} x {ARRAY_SIDE} URA, {N_SCATTERERS} static "
            f"scatterers per frame, simulated on the fly along a constant twist (v = {list(VELOCITY_MPS)} m/s, "
            f"yaw rate {r['yaw_rate_deg_s']:g} deg/s; {r['distance_m']:.0f} m driven); `register_frame` = estimator + online back end.",
            "",
            f"| frames | estimator | back end | RSS after {r['checkpoint']} frames MiB | RSS at the end MiB | growth MiB "
            "| median ms/frame | p99 ms/frame | simulation median ms/frame | invalid share | final position error m |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
            f"| {r['frames']} | {r['estimator']} | {r['backend']} | {r['rss_checkpoint_mib']:.1f} | {r['rss_end_mib']:.1f} "
            f"| {growth:.1f} | {r['median_ms']:.2f} | {r['p99_ms']:.2f} | {r['simulate_median_ms']:.2f} "
            f"| {r['invalid_share']:.2f} | {r['final_position_error_m']:.2f} |",
            "",
        ]
    )
    write_result("bench_stream.md", text)


if __name__ == "__main__":
    main()

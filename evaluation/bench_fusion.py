"""Per-update latency of iSAM2 and the EKF over 1000 radar updates at 54 Hz.

Synthesises 1000 noisy twist estimates along a smooth drive, feeds each back end one
update at a time and times every ``add`` call (time.perf_counter); reports the median and
99th percentile [ms] in ``evaluation/results/bench_fusion.md``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, write_result  # noqa: E402

from radar_odom.fusion import make_backend, make_steps  # noqa: E402
from radar_odom.fusion.synthetic import DEFAULT_RADAR_STD, simulate_estimates, smooth_drive  # noqa: E402
from radar_odom.motion import se3_exp  # noqa: E402

N_UPDATES = 1000
RATE_HZ = 54.0
SEED = 0
EXTRINSICS = se3_exp([1.5, -0.6, 0.4, 0.0, 0.05, 0.4])


def latencies_ms(backend: str) -> np.ndarray:
    """Per-update wall time [ms] of one back end over the synthetic run."""
    truth, times = smooth_drive(N_UPDATES, RATE_HZ)
    est = simulate_estimates(truth, times, DEFAULT_RADAR_STD, np.random.default_rng(SEED), extrinsics=EXTRINSICS)
    steps = make_steps(est, EXTRINSICS)
    fusion = make_backend(backend, covariances=False) if backend.startswith("gtsam") else make_backend(backend)
    out = np.empty(len(steps))
    for k, step in enumerate(steps):
        t0 = time.perf_counter()
        fusion.add(step)
        out[k] = (time.perf_counter() - t0) * 1e3
    return out


def main() -> None:
    rows = []
    for name in ("gtsam-isam2", "ekf"):
        lat = latencies_ms(name)
        rows.append(f"| {name} | {np.median(lat):.3f} | {np.percentile(lat, 99):.3f} | {lat.max():.3f} |")
    text = "\n".join(
        [
            "# Fusion per-update latency",
            "",
            f"{N_UPDATES} updates at {RATE_HZ:g} Hz (budget {1e3 / RATE_HZ:.1f} ms per update), one `add` per update,",
            "iSAM2 without marginal covariances.",
            "",
            f"Machine: {machine()}",
            "",
            "| back end | median [ms] | p99 [ms] | max [ms] |",
            "|---|---|---|---|",
            *rows,
            "",
        ]
    )
    write_result("bench_fusion.md", text)


if __name__ == "__main__":
    main()

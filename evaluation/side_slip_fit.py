"""The rear axle's side slip on a recorded drive: the compliance the simulated car uses.

    python evaluation/side_slip_fit.py [SEQUENCE_DIR]

(default ``$RADARSCENES_DIR/sequence_105``). Odometry records only the speed and yaw rate, so
a car simulated from it would follow the no-slip model exactly. The recorded poses (RadarScenes'
car frame sits at the rear axle) say otherwise: the arcs that join consecutive poses
(``CarTrajectory`` in ``"poses"`` mode), averaged over 0.5 s against the pose noise, have a
lateral velocity that grows with the lateral acceleration ``a_y = vx wz``. This prints it by
bins of ``|a_y|`` and the least-squares compliance ``D`` of ``vy = -D vx^2 wz + c`` (speeds above
2 m/s), and writes ``evaluation/results/side_slip_fit.md``. ``DriveConfig.side_slip_rad_per_mps2``
is this number.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import write_result  # noqa: E402

DEFAULT = Path(os.environ.get("RADARSCENES_DIR", "radarscenes")) / "sequence_105"
"""The RadarScenes sequence, under the folder the ``RADARSCENES_DIR`` environment variable names."""
WINDOW_S = 0.5
"""Averaging window against the poses' noise [s]."""


def main() -> None:
    from radar_odom.scenes.radarscenes import open_sequence

    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    if not path.is_dir():
        raise SystemExit(f"{path}: no such sequence folder; give one or set RADARSCENES_DIR")
    car = open_sequence(path).car_trajectory("poses")
    dt = float(np.median(np.diff(car.times_s)))
    n = max(int(round(WINDOW_S / dt)), 1)
    kernel = np.ones(n) / n
    vx, vy, wz = (np.convolve(a, kernel, mode="valid") for a in (car.vx_mps, car.vy_mps, car.yaw_rate_radps))
    moving = vx > 2.0
    a_y = vx * wz
    design = np.column_stack([-(vx**2) * wz, np.ones_like(vx)])[moving]
    (compliance, offset), *_ = np.linalg.lstsq(design, vy[moving], rcond=None)
    lines = [
        f"`python evaluation/side_slip_fit.py {path.name}`: rear-axle lateral velocity of the recorded",
        f"poses, averaged over {WINDOW_S:g} s, speeds above 2 m/s ({moving.sum()} samples, "
        f"{car.times_s[-1] - car.times_s[0]:.0f} s).",
        "",
        "| abs(a_y) m/s^2 | samples | mean vy * sign(wz) m/s | std vy m/s | mean -D vx^2 abs(wz) m/s |",
        "|---|---:|---:|---:|---:|",
    ]
    for lo, hi in ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, math.inf)):
        sel = moving & (np.abs(a_y) >= lo) & (np.abs(a_y) < hi)
        if not sel.any():
            continue
        model = -compliance * vx[sel] ** 2 * np.abs(wz[sel])
        lines.append(
            f"| {lo:g}-{hi:g} | {sel.sum()} | {np.mean(vy[sel] * np.sign(wz[sel])):.4f} | "
            f"{np.std(vy[sel]):.4f} | {np.mean(model):.4f} |"
        )
    lines += [
        "",
        f"Fit `vy = -D vx^2 wz + c`: D = {compliance:.5f} rad per m/s^2 "
        f"({math.degrees(compliance) * 9.80665:.2f} deg/g), c = {offset:.4f} m/s.",
    ]
    write_result("side_slip_fit.md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()

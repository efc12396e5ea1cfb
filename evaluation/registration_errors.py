"""The scan-to-scan registrations' yaw-rate errors on a RadarScenes sequence, against its reference.

    RADARSCENES_DIR=... python evaluation/registration_errors.py [--sequence DIR]

Runs the Doppler twist filter alone (no registration enters it) and registers every accepted
scan's static detections against its radar's previous scan with the defaults of
``radar_odom.scan_registration`` but no azimuth-sweep limit and no model error, so that the
tables show what those two settings rest on:

1. per radar and azimuth-sweep band (the pairs' parallax): the registrations' yaw-rate error
   against the reference (median and robust spread, 1.4826 MAD);
2. per radar, within the default sweep limit, the error over the claimed standard deviation
   for several model errors, on each half of the drive (the first half calibrates, the second
   checks): its RMS over the registrations within the filter's gate (|z| <= 3.29,
   chi-square(1)'s 99.9 % point; 1 is consistent), and the share beyond the gate.

The reference's lag behind the radars' stamps is fitted on the filter's forward speed as the
odometry's metrics do. Writes ``evaluation/results/registration_errors.md``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import machine, write_result  # noqa: E402
from _scenes import scene_source  # noqa: E402

from radar_odom.datasets import RadarScenesDataset  # noqa: E402
from radar_odom.planar_odometry import PlanarTwistFilter, scan_velocity  # noqa: E402
from radar_odom.recording_odometry import estimate_time_offset  # noqa: E402
from radar_odom.scan_registration import RegistrationConfig, ScanRegistration  # noqa: E402

SWEEP_BANDS = ((0.0, 0.02), (0.02, 0.04), (0.04, 0.06), (0.06, 0.1), (0.1, 0.2), (0.2, math.inf))
MODEL_ERRORS = (0.0, 0.0015, 0.002, 0.0025, 0.004)
GATE = 3.29  # chi-square(1)'s 99.9 % point, the filter's gate, as a z-score


def _robust(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def measure(sequence: Path, limit: int | None = None) -> dict[str, np.ndarray]:
    """The registrations of the Doppler-only run with the reference's yaw rate beside them."""
    data = RadarScenesDataset(sequence)
    filt = PlanarTwistFilter(data.mountings)
    reg = ScanRegistration(RegistrationConfig(yaw_model_error_rad=0.0, max_azimuth_sweep_rad=math.pi))
    rows, times, speeds = [], [], []
    for k, scan in enumerate(data.scans()):
        if limit is not None and k >= limit:
            break
        fit = scan_velocity(scan)
        upd = filt.update(fit)
        times.append(upd.time_s)
        speeds.append(upd.twist[0])
        m = reg.measure(scan, fit.static if upd.accepted else None, fit.velocity_mps, float(upd.twist[2]),
                        fit.covariance)
        if m is not None:
            formal = m.std_radps * m.interval_s  # rotation std without model error [rad]
            rows.append((m.time_s, m.sensor_id, m.yaw_rate_radps, formal, m.interval_s, m.azimuth_sweep_rad))
    truth = data.ground_truth()
    offset = estimate_time_offset(np.asarray(times), np.asarray(speeds), truth)
    a = np.asarray(rows)
    _, reference = truth.interpolate(a[:, 0] + offset)  # the measurement is referred to the scan's time
    return {"time": a[:, 0], "sensor": a[:, 1].astype(int), "error": a[:, 2] - reference, "formal_rad": a[:, 3],
            "interval": a[:, 4], "sweep": a[:, 5], "offset": np.array(offset)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--sequence", default=None, help="a sequence folder (default: RADARSCENES_DIR/sequence_105)")
    p.add_argument("--limit", type=int, default=None, help="scans at most (a smoke run)")
    a = p.parse_args()
    sequence = Path(a.sequence or scene_source("sequence_105"))
    r = measure(sequence, a.limit)
    sensors = sorted(set(r["sensor"].tolist()))
    lines = ["| radar | azimuth sweep [rad] | registrations | median error [rad/s] | robust spread [rad/s] |",
             "|---|---|---|---|---|"]
    for s in sensors:
        for lo, hi in SWEEP_BANDS:
            m = (r["sensor"] == s) & (np.abs(r["sweep"]) >= lo) & (np.abs(r["sweep"]) < hi)
            if np.count_nonzero(m) < 20:
                continue
            lines.append(f"| {s} | {lo:g}-{hi:g} | {np.count_nonzero(m)} | {np.median(r['error'][m]):+.4f} | "
                         f"{_robust(r['error'][m]):.4f} |")
    limit = RegistrationConfig().max_azimuth_sweep_rad
    half = r["time"] < np.median(r["time"])
    z_lines = ["| radar | half | registrations | " + " | ".join(f"model error {e:g} rad" for e in MODEL_ERRORS) + " |",
               "|---|---|---|" + "---|" * len(MODEL_ERRORS)]
    for s in sensors:
        for name, h in (("first", half), ("second", ~half)):
            m = (r["sensor"] == s) & (np.abs(r["sweep"]) <= limit) & h
            if np.count_nonzero(m) < 20:
                continue
            cells = []
            for e in MODEL_ERRORS:
                std = np.sqrt(r["formal_rad"][m] ** 2 + e**2) / r["interval"][m]
                z = r["error"][m] / std
                inside = np.abs(z) <= GATE
                cells.append(f"{np.sqrt(np.mean(z[inside] ** 2)):.2f} ({100 * np.mean(~inside):.0f} %)")
            z_lines.append(f"| {s} | {name} | {np.count_nonzero(m)} | " + " | ".join(cells) + " |")
    text = (
        f"# Scan-to-scan registrations on {sequence.name}: yaw-rate errors against the reference\n\n"
        f"Machine: {machine()}. Command: `RADARSCENES_DIR=... python evaluation/registration_errors.py`"
        f"{f' --limit {a.limit}' if a.limit else ''}. Deterministic. The Doppler filter alone runs; every accepted "
        f"scan is registered against its radar's previous one (defaults, but no sweep limit and no model error). "
        f"Reference lag used: {float(r['offset']):+.3f} s.\n\n"
        "## Error by azimuth sweep\n\n" + "\n".join(lines) + "\n\n"
        f"## Normalised error within the sweep limit ({limit:g} rad)\n\n"
        "The claimed standard deviation is the pairs' residuals (with the azimuth-scale term) and a model error "
        "per registration. Each cell: the RMS of the normalised error over the registrations within the "
        "filter's gate (|z| <= 3.29; 1 is consistent), and in brackets the share beyond it.\n\n" + "\n".join(z_lines) + "\n"
    )
    write_result("registration_errors.md", text)


if __name__ == "__main__":
    main()

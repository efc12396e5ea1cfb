"""What the proposed estimator's frame gates change, and how honest its covariance is on the scenes.

    python evaluation/realistic_checks.py gates
    python evaluation/realistic_checks.py covariance
    python evaluation/realistic_checks.py calibration RUN_DIR
    python evaluation/realistic_checks.py consistency [--frames 100:400:10] [--seed 0] [--trials 12]
    python evaluation/realistic_checks.py rates [--frames 100:400:10] [--seed 0]

``gates``: `yuan` (and `yuan-pattern-search`) with and without the frame gates
(``max_doppler_disagreement``, ``max_rate_radps``) on case A trials 0-29 and case B at 60 %
movers, trials 0-7 (how many estimates differ), and the velocity RMSE on scene1 frames
400-439 and 150-169 with and without them.
``covariance``: every 6th frame of 100-399 of scene1 and scene2 through `yuan`: the median
squared Mahalanobis velocity error (chi^2(3) median 2.37) by the number of inlier cells.
``calibration``: from the ``estimates/*.json`` of a ``radar-odom evaluate`` run, per scene
and method, percentiles of |error| / sigma of vx, vy, vz, the velocity NEES, and the rms error
and median claimed sigma per axis on the frames above chi^2(3)'s 99 % point and on the others.
``consistency``: `yuan` on the frames ``--frames`` (start:stop:step) of scene1 and scene2 (noise
seed ``--seed``) and on case A trials 0 to ``--trials - 1`` (Monte Carlo seed ``--seed``): mean
3-dof velocity NEES (3 when consistent), share of frames above chi^2(3)'s 99 % point 11.34,
share of frames that claim their rotation, RMS rotation-rate error on those, and APE vx, vy,
vz with `kellner`'s on the same scene frames.

``rates``: `yuan` on the frames ``--frames`` of sequence_105 (when
``RADARSCENES_DIR`` is set), scene1 and scene2: the velocity inliers' residuals at the true
velocity by range band (Hann window), how many frames' near cells share one sign, and the velocity NEES
with the direction-rate weights and their shared term, with the weights alone, and with
neither (docs/method.md, Eqs. (M72), (M73)).

Writes ``evaluation/results/realistic_checks_<part>.md`` and prints the same text.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _bench import write_result  # noqa: E402

from radar_odom.egomotion.base import make_estimator  # noqa: E402

NO_GATES = {"max_doppler_disagreement": None, "max_rate_radps": None}
SCENE1_FRAMES = list(range(400, 440)) + list(range(150, 170))


def _truth(frame) -> np.ndarray:
    return np.concatenate([frame.truth.velocity_mps, frame.truth.angular_velocity_radps])


def gates() -> list[str]:
    """Estimates with and without the frame gates (see the module notes)."""
    from radar_odom.montecarlo import CASES, TrialSpec, simulate_trial
    from radar_odom.scenes import open_drive

    lines = ["| draws | method | estimates that differ |", "|---|---|---:|"]
    for case, point, trials, methods in (
        ("A", 0, 30, ("yuan", "yuan-pattern-search")),
        ("B", 3, 8, ("yuan",)),
    ):
        c = CASES[case]
        frames = [
            simulate_trial(TrialSpec(0, point, k, c.points[point], c.radar, methods))[0]
            for k in range(trials)
        ]
        for m in methods:
            on, off = make_estimator(m), make_estimator(m, **NO_GATES)
            changed = sum(
                not np.array_equal(on.process_frame(f).twist, off.process_frame(f).twist, equal_nan=True)
                for f in frames
            )
            point_label = "" if c.points[point].label == case else f" {c.points[point].label}"
            label = f"case {case}{point_label}, trials 0-{trials - 1}"
            lines.append(f"| {label} | `{m}` | {changed} of {trials} |")
    drive = open_drive("scene1")
    frames = [drive.frame(k) for k in SCENE1_FRAMES]
    lines += [
        "",
        "scene1 frames 400-439 and 150-169, `yuan`:",
        "",
        "| gates | valid | RMSE vx | vy | vz [m/s] | Doppler fallbacks |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, options in (("off", NO_GATES), ("on (default)", {})):
        est = make_estimator("yuan", **options)
        results = [(est.process_frame(f), f) for f in frames]
        err = np.array([r.twist[:3] - _truth(f)[:3] for r, f in results if r.valid])
        fallbacks = sum(r.valid and r.diagnostics.get("velocity_source") == "doppler" for r, _ in results)
        rmse = np.sqrt(np.mean(err**2, axis=0))
        lines.append(
            f"| {label} | {len(err)} | {rmse[0]:.3f} | {rmse[1]:.3f} | {rmse[2]:.3f} | {fallbacks} |"
        )
    return lines


def covariance() -> list[str]:
    """Median squared Mahalanobis velocity error of `yuan` on the scenes, by inlier count."""
    from radar_odom.scenes import open_drive

    rows = []
    for scene in ("scene1", "scene2"):
        drive, est = open_drive(scene), make_estimator("yuan")
        for k in range(100, 400, 6):
            frame = drive.frame(k)
            r = est.process_frame(frame)
            if r.valid:
                e = r.velocity_mps - frame.truth.velocity_mps
                m2 = float(e @ np.linalg.solve(r.covariance[:3, :3], e))
                rows.append(
                    (m2, r.diagnostics["velocity_inliers"], r.diagnostics["velocity_source"] == "doppler")
                )
    m2, inliers, doppler = (np.array(c) for c in zip(*rows))
    lines = [
        f"{len(rows)} valid frames (every 6th of 100-399, scene1 and scene2); chi^2(3) median 2.37.",
        "",
        "| frames | n | median squared Mahalanobis velocity error |",
        "|---|---:|---:|",
        f"| all | {m2.size} | {np.median(m2):.1f} |",
    ]
    for lo, hi in ((0, 8), (8, 12), (12, 20), (20, 10**6)):
        sel = (inliers >= lo) & (inliers < hi)
        if sel.any():
            name = f"{lo}+ inliers" if hi == 10**6 else f"{lo}-{hi - 1} inliers"
            lines.append(f"| {name} | {sel.sum()} | {np.median(m2[sel]):.1f} |")
    if doppler.any():
        lines.append(f"| Doppler fallback | {doppler.sum()} | {np.median(m2[doppler]):.1f} |")
    return lines


def calibration(run: Path) -> list[str]:
    """Percentiles of |error| / sigma, cells used, and the velocity NEES per scene and method from
    a run's estimates; for the frames whose NEES is above 11.34 and for the others, the rms
    velocity error and the median claimed standard deviation per axis."""
    lines = [
        "| scene / method | cells used (median) | p50 vx, vy, vz | p90 vx, vy, vz | velocity NEES mean; > 11.34 "
        "| above 11.34: rms error / median sigma vx, vy, vz [mm/s] | the others: rms error / median sigma [mm/s] |",
        "|---|---:|---|---|---|---|---|",
    ]
    for path in sorted((run / "estimates").glob("*.json")):
        z, cells, errs, stds, nees = [], [], [], [], []
        for item in json.loads(path.read_text()):
            if item["valid"]:
                err = np.array(item["error"]["velocity_mps"], dtype=float)
                cov = np.array(item["covariance"], dtype=float)[:3, :3]
                std = np.sqrt(np.diag(cov))
                z.append(np.abs(err) / std)
                cells.append(item["n_detections"])
                errs.append(err)
                stds.append(std)
                nees.append(float(err @ np.linalg.solve(cov, err)))
        if z:
            p50, p90 = np.percentile(np.array(z), [50, 90], axis=0)
            fmt = lambda p: ", ".join(f"{x:.1f}" for x in p)  # noqa: E731
            errs, stds, nees = np.array(errs) * 1e3, np.array(stds) * 1e3, np.array(nees)
            above = nees > 11.34

            def split(mask: np.ndarray) -> str:
                if not mask.any():
                    return "-"
                rms = np.sqrt(np.mean(errs[mask] ** 2, axis=0))
                med = np.median(stds[mask], axis=0)
                return ", ".join(f"{r:.2g} / {m:.2g}" for r, m in zip(rms, med))

            name = path.stem.replace("__", " / ")
            lines.append(
                f"| {name} | {np.median(cells):.0f} | {fmt(p50)} | {fmt(p90)} | {nees.mean():.2f}; {above.mean():.3f} "
                f"| {split(above)} | {split(~above)} |"
            )
    return lines


def consistency(frames: range, seed: int, trials: int) -> list[str]:
    """Velocity NEES, rotation claims and APE of `yuan` (and `kellner`) on scene frames and case A."""
    from radar_odom.metrics import (
        claimed_rotation_rmse,
        fraction_above,
        rotation_claim_fraction,
        rotation_nees,
        velocity_ape,
        velocity_nees,
        velocity_nees_values,
    )
    from radar_odom.montecarlo import CASES, TrialSpec, simulate_trial
    from radar_odom.scenes import DriveConfig, open_drive

    def fmt(x, spec=".3f"):
        return "-" if x is None or not np.isfinite(x) else format(x, spec)

    lines = [
        f"`yuan`: scene frames {frames.start}:{frames.stop}:{frames.step} (noise seed {seed}); case A trials "
        f"0-{trials - 1} (seed {seed}). NEES: 3-dof velocity, 3 when consistent; > 11.34: share above "
        "chi^2(3)'s 99 % point (1 % when consistent).",
        "",
        "| data | valid | velocity NEES | > 11.34 | rotation claimed | rate RMS wx, wy, wz on claiming "
        "[rad/s] | rotation NEES | APE vx, vy, vz [m/s] | kellner APE vx, vy, vz |",
        "|---|---:|---:|---:|---:|---|---:|---|---|",
    ]
    runs = []
    for scene in ("scene1", "scene2"):
        drive = open_drive(scene, DriveConfig(seed=seed))
        runs.append((scene, [drive.frame(k) for k in frames]))
    case = CASES["A"]
    runs.append((
        "case A",
        [simulate_trial(TrialSpec(seed, 0, k, case.points[0], case.radar, ("yuan",)))[0] for k in range(trials)],
    ))
    for label, data in runs:
        truth = np.array([_truth(f) for f in data])
        results = [make_estimator("yuan").process_frame(f) for f in data]
        nees_values = velocity_nees_values(results, truth)
        ape = velocity_ape(results, truth)
        rates = claimed_rotation_rmse(results, truth)
        row = [
            label,
            f"{ape.n_valid} of {ape.n_frames}",
            fmt(velocity_nees(results, truth), ".2f"),
            fmt(fraction_above(nees_values), ".2f"),
            fmt(rotation_claim_fraction(results), ".2f"),
            "-" if rates is None else ", ".join(f"{x:.3f}" for x in rates),
            fmt(rotation_nees(results, truth), ".2f"),
            ", ".join(f"{ape[a]:.4f}" for a in ("vx", "vy", "vz")),
        ]
        if label.startswith("scene"):
            kellner = velocity_ape([make_estimator("kellner").process_frame(f) for f in data], truth)
            row.append(", ".join(f"{kellner[a]:.4f}" for a in ("vx", "vy", "vz")))
        else:
            row.append("-")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _rate_cells(frame, estimator) -> tuple[np.ndarray, np.ndarray]:
    """Ranges [m] and residuals at the true velocity [m/s] of the velocity inliers of the frame
    ``estimator`` has just estimated (its ``last_cells``)."""
    from radar_odom.egomotion.cells import measure_cells

    cfg = estimator.config
    cells = measure_cells(frame, cfg.cells, cfg.groups(frame.radar.n_chirps), cfg.group_length)
    where = {(m, n): j for j, (m, n) in enumerate(zip(cells.range_bins, cells.doppler_bins))}
    kept = estimator.last_cells
    idx = np.array([where[(m, n)] for m, n in zip(kept.range_bins, kept.doppler_bins)])[kept.velocity_inliers]
    truth = frame.truth.velocity_mps
    residual = kept.fine_mps[kept.velocity_inliers] - cells.effective_directions[idx] @ truth
    return cells.ranges_m[idx], residual


def rates(frames: range, seed: int) -> list[str]:
    """Cells' residuals at the true velocity by range, and the velocity NEES with and without
    the direction-rate weights and their shared term (docs/method.md, Eqs. (M72), (M73))."""
    import os

    from _scenes import scene_source

    from radar_odom.egomotion.yuan import YuanEstimator
    from radar_odom.metrics import fraction_above, velocity_nees, velocity_nees_values
    from radar_odom.scenes import DriveConfig, open_drive

    scenes = ["scene1", "scene2"]
    if os.environ.get("RADARSCENES_DIR"):
        scenes.insert(0, scene_source("sequence_105"))
    variants = {
        "rate weights, shared": {},
        "rate weights only": {"rate_error_shared": False},
        "weights of (M40)": {"rate_weighting": False, "rate_error_shared": False},
    }
    bands = ((0, 5), (5, 8), (8, 12), (12, 20), (20, 1000))
    lines = [
        f"`yuan` on frames {frames.start}:{frames.stop}:{frames.step} (noise seed {seed}). Residual: a velocity "
        "inlier's fine u . v minus a_k . v_true (Hann window, weights of (M40)). NEES: the default window "
        "choice. Shared sign: frames whose cells nearer than 8 m (at least 3) have a mean residual beyond "
        "twice its standard error, of all frames with such cells and of those whose velocity NEES (Hann window, "
        "weights of (M40)) is above 11.34.",
        "",
        "| scene | cells nearer than 5 m / 5-8 / 8-12 / 12-20 / beyond 20 m: residual rms [mm/s] (cells) | shared sign: "
        "all frames; frames above 11.34 "
        "| " + " | ".join(f"NEES, > 11.34: {v}" for v in variants) + " |",
        "|---|---|---:|" + "---|" * len(variants),
    ]
    for scene in scenes:
        drive = open_drive(scene, DriveConfig(seed=seed))
        data = [drive.frame(k) for k in frames]
        truth = np.array([_truth(f) for f in data])
        ranges, residuals, shared, n_near, shared_bad, n_bad = [], [], 0, 0, 0, 0
        base = YuanEstimator(window="hann", rate_weighting=False, rate_error_shared=False)
        cells_row = []
        for f in data:
            result = base.process_frame(f)
            if not result.valid:
                continue
            r, e = _rate_cells(f, base)
            ranges.append(r)
            residuals.append(e)
            near = e[r < 8]
            if near.size >= 3:
                one_sign = abs(near.mean()) > 2 * near.std(ddof=1) / np.sqrt(near.size)
                n_near += 1
                shared += one_sign
                if velocity_nees_values([result], _truth(f)[None])[0] > 11.34:
                    n_bad += 1
                    shared_bad += one_sign
        r, e = np.concatenate(ranges), np.concatenate(residuals)
        for lo, hi in bands:
            m = (r >= lo) & (r < hi)
            cells_row.append(f"{np.sqrt(np.mean(e[m] ** 2)) * 1e3:.2f} ({np.count_nonzero(m)})" if m.any() else "-")
        row = [Path(str(scene)).name, " / ".join(cells_row), f"{shared} of {n_near}; {shared_bad} of {n_bad}"]
        for opts in variants.values():
            results = [YuanEstimator(**opts).process_frame(f) for f in data]
            values = velocity_nees_values(results, truth)
            row.append(f"{velocity_nees(results, truth):.2f}, {fraction_above(values):.2f}")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _frame_range(text: str) -> range:
    try:
        start, stop, step = (int(x) for x in text.split(":"))
        return range(start, stop, step)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected start:stop:step, got {text!r}") from None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("part", choices=("gates", "covariance", "calibration", "consistency", "rates"))
    p.add_argument("run", nargs="?", type=Path, help="output folder of radar-odom evaluate (calibration)")
    p.add_argument(
        "--frames", type=_frame_range, default=range(100, 400, 10), help="consistency, rates: start:stop:step"
    )
    p.add_argument("--seed", type=int, default=0, help="consistency, rates: noise seed of the scenes (and case A)")
    p.add_argument("--trials", type=int, default=12, help="consistency: case A trials")
    args = p.parse_args()
    if args.part == "calibration":
        if args.run is None or not (args.run / "estimates").is_dir():
            p.error("calibration needs RUN_DIR, the --out folder of a radar-odom evaluate run")
        lines = [f"`python evaluation/realistic_checks.py calibration {args.run}`", ""] + calibration(
            args.run
        )
    elif args.part == "consistency":
        f = args.frames
        lines = [
            f"`python evaluation/realistic_checks.py consistency --frames {f.start}:{f.stop}:{f.step} "
            f"--seed {args.seed} --trials {args.trials}`",
            "",
        ] + consistency(args.frames, args.seed, args.trials)
    elif args.part == "rates":
        f = args.frames
        lines = [
            f"`python evaluation/realistic_checks.py rates --frames {f.start}:{f.stop}:{f.step} --seed {args.seed}`"
            + (" (RADARSCENES_DIR set)" if __import__("os").environ.get("RADARSCENES_DIR") else ""),
            "",
        ] + rates(args.frames, args.seed)
    else:
        lines = [f"`python evaluation/realistic_checks.py {args.part}`", ""] + globals()[args.part]()
    write_result(f"realistic_checks_{args.part}.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

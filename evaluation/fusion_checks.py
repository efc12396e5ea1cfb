"""Checks of the fusion on a stored run of the main job: never worse than dead reckoning,
iSAM2 equal to batch, and well posed (tiny changes of the estimates change no ATE).

    python evaluation/fusion_checks.py [RUN_DIR]   # default evaluation/results/evaluate/default

Reads the run's per-frame estimates (``estimates/<scene>__<method>.json``) and ground truth
(``trajectories/<scene>/<method>__ground_truth.tum``), fuses them again with the main job's
default settings (the car model on, the car's stated dynamics) and prints, for every scene
and method with at least 90 % valid frames:

* the ATE of every back end and mode divided by dead reckoning's (the acceptance bar: at
  most 1.05), and for a method whose dead reckoning uses its own rotation (it claims
  rotation on some frame) the IMU back ends' ratio;
* the distance between the smoothed iSAM2 final pose and the batch one [m];
* the largest relative change of any ATE when every estimate is perturbed by a relative
  1e-7 (seeded), which is what another machine's rounding does.

Writes ``evaluation/results/fusion/fusion_checks.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from radar_odom.egomotion.base import UNOBSERVED_VARIANCE, EgoMotion, ego_motion_from_json
from radar_odom.evaluate import DEFAULT_FUSION, EvaluationConfig, _imu
from radar_odom.fusion.api import backend_class, run_backend
from radar_odom.fusion.base import interval_bounds, make_steps
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.metrics import evo_ape
from radar_odom.scenes import open_drive

HERE = Path(__file__).resolve().parent
STORED = HERE / "results" / "evaluate" / "default"
OUT = HERE / "results" / "fusion"
PERTURBATION = 1e-7


def perturbed(estimates: list[EgoMotion], rng: np.random.Generator) -> list[EgoMotion]:
    out = []
    for e in estimates:
        if not e.valid:
            out.append(e)
            continue
        f = 1 + PERTURBATION * rng.standard_normal(6)
        out.append(
            EgoMotion(e.time_s, e.velocity_mps * f[:3], e.angular_velocity_radps * f[3:], e.covariance, e.n_detections, True, e.method)
        )
    return out


def ates(estimates, truth, extrinsics, cfg, imu) -> dict[tuple[str, str], float]:
    steps = make_steps(estimates, extrinsics, cfg)
    out: dict[tuple[str, str], float] = {}
    finals: dict[tuple[str, str], np.ndarray] = {}
    for backend in DEFAULT_FUSION:
        cls = backend_class(backend)
        trajs = run_backend(steps, backend, initial_pose=truth.poses[0], imu=imu if cls.needs_imu else None, config=cfg)
        for mode, traj in trajs.items():
            out[(backend, mode)] = evo_ape(traj, truth, align=True)
            finals[(backend, mode)] = traj.poses[-1]
    out[("isam2-vs-batch", "final m")] = float(
        np.linalg.norm(finals[("gtsam-isam2", "smoothed")][:3, 3] - finals[("gtsam-batch", "smoothed")][:3, 3])
    )
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", nargs="?", type=Path, default=STORED)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args()
    settings = json.loads((args.run / "settings.json").read_text())
    config = EvaluationConfig()
    cfg = config.fusion_config
    lines = [
        "# Fusion checks",
        "",
        f"`python evaluation/fusion_checks.py {args.run.relative_to(HERE.parent) if args.run.is_relative_to(HERE.parent) else args.run}`"
        f" (seed {settings['command_equivalent']['seed']}); ATE after SE(3) alignment, divided by dead reckoning's.",
        "",
    ]
    header = None
    rows = []
    for path in sorted((args.run / "estimates").glob("*.json")):
        scene, method = path.stem.split("__")
        estimates = [ego_motion_from_json(d) for d in json.loads(path.read_text())]
        valid = sum(e.valid for e in estimates)
        if valid < 0.9 * len(estimates):
            rows.append(f"| {scene} | {method} | {valid}/{len(estimates)} valid: not checked |")
            continue
        truth_tum = Trajectory.from_tum(args.run / "trajectories" / scene / f"{method}__ground_truth.tum")
        source = {s["label"]: s["scene"] for s in settings["scenes"]}[scene]  # a name or a sequence folder
        drive = open_drive(source, config.drive_config)
        bounds = interval_bounds([e.time_s for e in estimates])
        truth = Trajectory(bounds, drive.car.poses(bounds))
        if not np.allclose(truth.positions, truth_tum.positions, atol=1e-4):
            raise SystemExit(f"{scene}: the stored ground truth differs from the drive's; was the run made with defaults?")
        imu = _imu(drive, bounds[0], bounds[-1], config.imu_rate_hz, config.seed, scene)
        extrinsics = drive.config.mounting.pose
        base = ates(estimates, truth, extrinsics, cfg, imu)
        again = ates(perturbed(estimates, np.random.default_rng(0)), truth, extrinsics, cfg, imu)
        dr = base[("dead-reckoning", "online")]
        keys = [k for k in base if k[0] not in ("dead-reckoning", "isam2-vs-batch")]
        if header is None:
            header = (
                "| scene | method | DR ATE m | "
                + " | ".join(f"{b} {m}" for b, m in keys)
                + " | iSAM2 - batch final m | max ATE change % |"
            )
            lines += [header, "|" + "---|" * (6 + len(keys) - 1)]
        change = max(abs(again[k] - base[k]) / max(base[k], 1e-12) * 100 for k in base if k[0] != "isam2-vs-batch")
        claims = any(e.valid and np.all(np.diag(e.covariance)[3:] < UNOBSERVED_VARIANCE / 10) for e in estimates)
        cells = [f"{base[k] / dr:.3f}" for k in keys]
        rows.append(
            f"| {scene} | {method}{' (own rotation)' if claims else ''} | {dr:.3f} | " + " | ".join(cells)
            + f" | {base[('isam2-vs-batch', 'final m')]:.4f} | {change:.3f} |"
        )
    text = "\n".join(lines + rows) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fusion_checks.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()

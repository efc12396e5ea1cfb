"""ATE against the strength of the motion prior on the built-in scenes: the default is chosen, not guessed.

    python evaluation/fusion_prior_sweep.py [--frames 400] [--cache DIR] [--workers W]

Runs the estimators on scene1 and scene2 once (``radar-odom evaluate``'s first stage; with
``--cache`` the frames' estimates are kept and reused), then fuses each method's estimates
with the graph smoother (``gtsam-isam2``, smoothed) and the filter (``ekf``) for motion priors whose
process noise is the car preset's (:meth:`radar_odom.fusion.VehicleDynamics.car`) times a
factor from 1e-4 (a prior 100 times stiffer in standard deviation) to 1e2, with the car
model on as in the main job. Prints and writes the ATE [m] of each, next to dead reckoning
of the same steps (``nan``: the back end failed, e.g. iSAM2 not converging), to
``evaluation/results/fusion/fusion_prior_sweep.md`` and draws
``fusion_prior_sweep.png`` (ATE / dead-reckoning ATE against the factor; 1 is the default).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from radar_odom.errors import RadarOdomError
from radar_odom.evaluate import DEFAULT_METHODS, EvaluationConfig, evaluate
from radar_odom.executor import make_executor
from radar_odom.fusion import FusionConfig, VehicleDynamics, VehicleModel
from radar_odom.fusion.api import run_backend
from radar_odom.fusion.base import interval_bounds, make_steps
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.metrics import evo_ape
from radar_odom.scenes import open_drive

OUT = Path(__file__).resolve().parent / "results" / "fusion"
FACTORS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2)
BACKENDS = ("gtsam-isam2", "ekf")
METHODS = DEFAULT_METHODS
"""The main job's estimators, so that its ``--cache`` serves this script too (methods with
fewer than 90 % valid frames are left out of the table)."""


def scaled(factor: float) -> FusionConfig:
    """The main job's fusion settings with the car's process noise times ``factor``."""
    car = VehicleDynamics.car()
    dyn = replace(
        car,
        accel_std_mps2=car.accel_std_mps2 * np.sqrt(factor),
        angular_accel_std_radps2=car.angular_accel_std_radps2 * np.sqrt(factor),
    )
    return FusionConfig(dynamics=dyn, vehicle=VehicleModel())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=400)
    p.add_argument("--cache", type=Path, default=None, help="keep / reuse the frames' estimates here")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args()
    config = EvaluationConfig(frames=args.frames, methods=METHODS, fusion=("dead-reckoning",))
    with make_executor(args.workers, None) as executor:
        result = evaluate(config, executor, progress=True, cache_dir=args.cache)
    table: dict[tuple[str, str], dict[str, float]] = {}
    for m in result.methods:
        if sum(e.valid for e in m.estimates) < 0.9 * len(m.estimates):
            continue
        drive = open_drive(m.scene, config.drive_config)
        bounds = interval_bounds([e.time_s for e in m.estimates])
        truth = Trajectory(bounds, drive.car.poses(bounds))
        for factor in FACTORS:
            cfg = scaled(factor)
            steps = make_steps(m.estimates, drive.config.mounting.pose, cfg)
            row = table.setdefault((m.scene, m.method), {})
            if factor == 1.0:
                dr = run_backend(steps, "dead-reckoning", initial_pose=truth.poses[0], config=cfg)["online"]
                row["dead-reckoning"] = evo_ape(dr, truth, align=True)
            for backend in BACKENDS:
                try:
                    trajs = run_backend(steps, backend, initial_pose=truth.poses[0], config=cfg)
                except RadarOdomError:  # e.g. iSAM2 not converging under a far too stiff prior
                    row[f"{backend}@{factor:g}"] = float("nan")
                    continue
                traj = trajs.get("smoothed", trajs.get("online"))
                row[f"{backend}@{factor:g}"] = evo_ape(traj, truth, align=True)
    header = "| scene | method | dead reckoning | " + " | ".join(
        f"{b} x{f:g}" for b in BACKENDS for f in FACTORS
    ) + " |"
    lines = [
        "# ATE [m] against the motion prior's strength (factor on the car preset's process noise)",
        "",
        f"`python evaluation/fusion_prior_sweep.py --frames {args.frames}`; seed 0; car model on.",
        "",
        header,
        "|" + "---|" * (3 + len(BACKENDS) * len(FACTORS)),
    ]
    for (scene, method), row in table.items():
        cells = [f"{row['dead-reckoning']:.3f}"] + [f"{row[f'{b}@{f:g}']:.3f}" for b in BACKENDS for f in FACTORS]
        lines.append(f"| {scene} | {method} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fusion_prior_sweep.md").write_text(text)
    print(text)

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(BACKENDS), sharey=True)
    for ax, backend in zip(axes, BACKENDS):
        for (scene, method), row in table.items():
            ratio = [row[f"{backend}@{f:g}"] / row["dead-reckoning"] for f in FACTORS]
            ax.semilogx(FACTORS, ratio, marker="o", label=f"{scene} {method}")
        ax.axvline(1.0, color="k", lw=0.8, ls="--")
        ax.axhline(1.0, color="grey", lw=0.8)
        ax.set_xlabel("factor on the car preset's process noise (1 = default)")
        ax.set_title(backend)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("ATE / dead-reckoning ATE")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out / "fusion_prior_sweep.png", dpi=110)
    print(f"wrote {args.out / 'fusion_prior_sweep.png'}")


if __name__ == "__main__":
    main()

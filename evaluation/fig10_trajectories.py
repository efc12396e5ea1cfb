"""Fig. 10 of Yuan et al. 2023: the methods' trajectories over the ground truth, per scene.

    python evaluation/fig10_trajectories.py --reuse
    python evaluation/fig10_trajectories.py --fusion gtsam-imu --reuse results  # any run with trajectories/

Reads the TUM trajectories of a stored run of the main job (default
evaluation/results/evaluate/default, made by
``radar-odom evaluate --out evaluation/results/evaluate/default --overwrite``) and draws, for each scene,
every method's fused car trajectory over the ground truth; writes
evaluation/results/paper/fig10_trajectories_<fusion>.png. Without --reuse it first evaluates
scene1 and scene2 again (--frames, --seed) into evaluation/results/evaluate/<scene>/.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from _scenes import parser, rows_for  # noqa: E402

from radar_odom.fusion.trajectory import Trajectory  # noqa: E402
from radar_odom.report import plot_trajectories  # noqa: E402

if __name__ == "__main__":
    p = parser(__doc__)
    p.add_argument(
        "--fusion", default="dead-reckoning", help="back end whose trajectories are drawn (smoothed where it smooths)"
    )
    p.add_argument("--scenes", default=None, help="comma-separated scene labels (default: all in the run)")
    args = p.parse_args()
    if args.reuse is not None:
        folders = {s.name: Path(args.reuse) for s in sorted((Path(args.reuse) / "trajectories").iterdir())}
    else:
        folders = {s: rows_for(args, s)[1] for s in ("scene1", "scene2")}
    scenes = args.scenes.split(",") if args.scenes else list(folders)
    fig, axes = plt.subplots(1, len(scenes), figsize=(6 * len(scenes), 5.5), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        tdir = folders[scene] / "trajectories" / scene
        files = sorted(tdir.glob(f"*__{args.fusion}__smoothed.tum")) or sorted(tdir.glob(f"*__{args.fusion}__online.tum"))
        trajs = {f.name.split("__")[0]: Trajectory.from_tum(f) for f in files}
        truth = Trajectory.from_tum(tdir / f"{next(iter(trajs))}__ground_truth.tum") if trajs else None
        plot_trajectories(ax, truth, trajs, f"{scene} ({args.fusion})")
        ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"fig10_trajectories_{args.fusion}.png"
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")

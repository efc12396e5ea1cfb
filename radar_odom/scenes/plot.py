"""Bird's-eye view of a drive: the scatterer map, the moving detections and the trajectories."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from radar_odom.atomic import atomic_path
from radar_odom.errors import DataFormatError
from radar_odom.scenes.drive import DriveConfig, build_scatterers
from radar_odom.scenes.radarscenes import RadarScenesSequence

__all__ = ["plot_birdseye"]


def plot_birdseye(
    sequence: RadarScenesSequence,
    out: str | os.PathLike[str],
    config: DriveConfig | None = None,
    dpi: int = 150,
) -> Path:
    """Write a PNG of the scene from above.

    Shows the thinned static scatterers (coloured by rcs), the moving detections, the car's
    rear-axle trajectory, the virtual radar's path and its field of view at the middle of the
    drive.

    Parameters
    ----------
    sequence : RadarScenesSequence
        The sequence.
    out : path
        PNG file to write.
    config : DriveConfig, optional
        Scatterer thinning, mounting, field of view and trajectory mode (default as
        :class:`~radar_odom.scenes.drive.Drive`).
    dpi : int
        Resolution [dots per inch].

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    DataFormatError
        If the folder of ``out`` does not exist (or the sequence's files are malformed).
    OutputError
        If the file cannot be written (written to a temporary name and renamed into place,
        so an existing file is kept).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    config = config or DriveConfig()
    out = Path(out)
    if not out.parent.is_dir():
        raise DataFormatError(f"{out}: cannot write, folder {out.parent} does not exist")
    car = sequence.car_trajectory(config.trajectory)
    scat = build_scatterers(sequence, car, config.scatterers)
    times = np.linspace(sequence.start_s, sequence.stop_s, 2000)
    cx, cy, _ = car.planar(times)
    radar_path = car.poses(times) @ config.mounting.pose

    fig = Figure(figsize=(9, 8))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    pos = scat.static_positions_m
    points = ax.scatter(
        pos[:, 0],
        pos[:, 1],
        c=scat.static_rcs_dbsm,
        s=0.6,
        cmap="viridis",
        vmin=-20,
        vmax=20,
        linewidths=0,
        rasterized=True,
    )
    fig.colorbar(points, ax=ax, label="static scatterer rcs [dBsm]", shrink=0.8)
    if scat.n_moving:
        m = scat.moving_positions_m
        ax.scatter(
            m[:, 0],
            m[:, 1],
            s=1.5,
            c="tab:red",
            linewidths=0,
            rasterized=True,
            label=f"moving detections ({scat.n_moving})",
        )
    ax.plot(cx, cy, color="black", lw=1.2, label="car (rear axle)")
    ax.plot(
        radar_path[:, 0, 3], radar_path[:, 1, 3], color="tab:orange", lw=0.8, ls="--", label="virtual radar"
    )
    ax.plot(cx[0], cy[0], "o", color="black", ms=5)
    ax.annotate("start", (cx[0], cy[0]), textcoords="offset points", xytext=(5, 5))
    # Field of view at mid-drive.
    mid = radar_path[len(radar_path) // 2]
    boresight = math.atan2(mid[1, 0], mid[0, 0])
    half = math.radians(config.azimuth_fov_deg)
    arc = boresight + np.linspace(-half, half, 30)
    wedge_x = np.concatenate([[mid[0, 3]], mid[0, 3] + config.max_range_m * np.cos(arc), [mid[0, 3]]])
    wedge_y = np.concatenate([[mid[1, 3]], mid[1, 3] + config.max_range_m * np.sin(arc), [mid[1, 3]]])
    ax.fill(wedge_x, wedge_y, color="tab:orange", alpha=0.15, label="field of view (mid-drive)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"{sequence.name}: {scat.n_static} static scatterers ({config.scatterers.voxel_m:g} m voxels, from "
        f"{scat.n_static_detections} detections), {sequence.duration_s:.1f} s",
        fontsize=9,
    )
    ax.legend(loc="best", fontsize=8, markerscale=4)
    fig.tight_layout()
    with atomic_path(out) as tmp:  # a failed write keeps an existing file
        fig.savefig(tmp, dpi=dpi, format=out.suffix.lstrip(".").lower() or "png")
    return out

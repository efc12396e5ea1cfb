"""What every loader hands out: scans, mountings, ground truth; and :func:`open_dataset`."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.scenes.radarscenes import SensorMounting

__all__ = ["Dataset", "GroundTruth", "Mounting", "Scan", "open_dataset", "read_tum_reference"]


Mounting = SensorMounting
"""Where a radar sits on the vehicle: ``sensor_id``, planar position ``x_m``, ``y_m`` (x
forward, y left) and boresight ``yaw_rad`` in the vehicle frame (RadarScenes' own mounting
record serves every loader)."""


@dataclass(frozen=True, eq=False)
class Scan:
    """One radar's detections of one measurement cycle.

    Raises
    ------
    DataFormatError
        If the per-detection arrays are not 1-D of one length, or the time is not finite.
    """

    time_s: float
    """Time stamp of the cycle [s]."""
    sensor_id: int
    """Which radar (a key of the data set's :attr:`Dataset.mountings`)."""
    range_m: NDArray[np.float64]
    """(n,) range from the sensor [m]."""
    azimuth_rad: NDArray[np.float64]
    """(n,) azimuth in the sensor frame, 0 at boresight, counter-clockwise [rad]."""
    radial_velocity_mps: NDArray[np.float64]
    """(n,) range rate, positive receding [m/s]."""
    elevation_rad: NDArray[np.float64] | None = None
    """(n,) elevation above the sensor's x-y plane [rad]; None for a radar that measures none."""

    def __post_init__(self) -> None:
        try:
            time_s = float(self.time_s)
        except (TypeError, ValueError):
            raise DataFormatError(f"Scan.time_s must be a number of seconds, got {self.time_s!r}") from None
        if not math.isfinite(time_s):
            raise DataFormatError(f"Scan.time_s must be finite, got {self.time_s!r}")
        object.__setattr__(self, "time_s", time_s)
        n = None
        for name in ("range_m", "azimuth_rad", "radial_velocity_mps", "elevation_rad"):
            value = getattr(self, name)
            if value is None:
                if name != "elevation_rad":
                    raise DataFormatError(f"Scan.{name}: expected a 1-D array of detections, got None")
                continue
            try:
                arr = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise DataFormatError(f"Scan.{name}: expected numbers, got {type(value).__name__}") from None
            if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
                raise DataFormatError(
                    f"Scan.{name}: expected a 1-D array of {n if n is not None else 'n'} detections, got shape {arr.shape}"
                )
            n = arr.shape[0]
            if name == "range_m" and np.any(arr < 0):
                raise DataFormatError(
                    f"Scan.range_m: ranges must not be negative, got {int(np.count_nonzero(arr < 0))} below 0 "
                    f"(smallest {float(np.nanmin(arr)):.3f} m)"
                )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return int(self.range_m.shape[0])


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The vehicle's reference motion: planar poses and twists at sample times.

    ``poses`` are vehicle-to-world (4, 4) matrices (z = 0, yaw only for a planar reference).
    """

    times_s: NDArray[np.float64]
    """(m,) increasing sample times [s]."""
    poses: NDArray[np.float64]
    """(m, 4, 4) vehicle-to-world poses [m]."""
    forward_speed_mps: NDArray[np.float64]
    """(m,) forward speed [m/s]."""
    yaw_rate_radps: NDArray[np.float64]
    """(m,) yaw rate, counter-clockwise [rad/s]."""
    source: str = ""
    """Where it comes from (e.g. ``"recorded odometry"``)."""

    def interpolate(self, times_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(forward speed, yaw rate) linearly interpolated at ``times_s`` (held at the ends)."""
        t = np.asarray(times_s, dtype=np.float64)
        return (
            np.interp(t, self.times_s, self.forward_speed_mps),
            np.interp(t, self.times_s, self.yaw_rate_radps),
        )


def read_tum_reference(path: str | os.PathLike[str]) -> GroundTruth:
    """A reference trajectory from a TUM file (``t x y z qx qy qz qw``, read by evo), as planar motion.

    The poses are projected on the x-y plane (yaw of the orientation); the forward speed and
    the yaw rate are the central differences of consecutive poses (the displacement in the
    vehicle's frame over the interval, and the change of yaw), so the reference's own noise is
    in them. Raises :class:`DataFormatError` for an unreadable file, fewer than 3 poses or
    times that do not increase.
    """
    from evo.tools import file_interface

    p = Path(path)
    try:
        traj = file_interface.read_tum_trajectory_file(str(p))
    except Exception as exc:  # evo raises its own FileInterfaceException and others
        raise DataFormatError(f"{p}: not a readable TUM trajectory ({exc})") from None
    t = np.asarray(traj.timestamps, dtype=np.float64)
    if t.size < 3 or np.any(np.diff(t) <= 0):
        raise DataFormatError(f"{p}: a reference needs at least 3 poses at increasing times, got {t.size}")
    poses = np.asarray(traj.poses_se3, dtype=np.float64)
    yaw = np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    xy = poses[:, :2, 3]
    # central differences of the planar motion, in the vehicle frame at each sample
    dxy = np.gradient(xy, t, axis=0)
    forward = np.cos(yaw) * dxy[:, 0] + np.sin(yaw) * dxy[:, 1]
    planar = np.zeros_like(poses)
    c, s = np.cos(yaw), np.sin(yaw)
    planar[:, 0, 0], planar[:, 0, 1], planar[:, 1, 0], planar[:, 1, 1] = c, -s, s, c
    planar[:, 2, 2] = planar[:, 3, 3] = 1.0
    planar[:, :2, 3] = xy
    return GroundTruth(t, planar, forward, np.gradient(yaw, t), source=f"{p.name} (TUM)")


@runtime_checkable
class Dataset(Protocol):
    """A recording as a stream of scans (what :func:`open_dataset` returns)."""

    name: str
    """A short name for reports."""

    @property
    def mountings(self) -> Mapping[int, Mounting]:
        """Each radar's mounting by sensor id."""

    @property
    def start_s(self) -> float:
        """Time of the first scan [s]."""

    @property
    def stop_s(self) -> float:
        """Time of the last scan [s]."""

    def scans(self, start_s: float | None = None, stop_s: float | None = None) -> Iterator[Scan]:
        """Scans with ``start_s <= time_s < stop_s`` in time order (default: all), read lazily."""

    def ground_truth(self) -> GroundTruth | None:
        """The reference motion, or None when the recording has none."""


def open_dataset(
    path: str | os.PathLike[str], mountings_path: str | os.PathLike[str] | None = None, **options: object
) -> Dataset:
    """Open a recording, choosing the loader from its layout.

    Parameters
    ----------
    path : path
        A RadarScenes sequence folder (``scenes.json`` and ``radar_data.h5``), or that
        folder's ``scenes.json`` / ``radar_data.h5``; a ROS 1 bag (``*.bag``) or a ROS 2 bag
        (a folder with ``metadata.yaml``) of ``sensor_msgs/PointCloud2`` radar topics.
    mountings_path : path, optional
        A mountings file in the loader's format (RadarScenes: ``sensors.json``; a bag:
        ``{"<topic>": {"x": .., "y": .., "yaw": ..}}``, required, it names the radar topics).
    **options
        For a bag: ``velocity_field``, ``velocity_sign``, ``xyz_fields``, ``reference_topic`` of
        :class:`~radar_odom.datasets.rosbag.RosbagDataset`.

    Returns
    -------
    Dataset

    Raises
    ------
    DataFormatError
        If the path does not exist or holds no layout a loader reads; the message lists the
        layouts that are read.
    """
    from radar_odom.datasets.radarscenes import RadarScenesDataset

    p = Path(path)
    if not p.exists():
        raise DataFormatError(f"{p}: no such file or folder")
    if (p.is_file() and p.suffix == ".bag") or (p.is_dir() and (p / "metadata.yaml").is_file()):
        from radar_odom.datasets.rosbag import RosbagDataset, read_topic_mountings

        if mountings_path is None:
            raise ConfigError(
                f"{p}: a bag needs a mountings file naming its radar topics, "
                '{"<topic>": {"x": m, "y": m, "yaw": rad}, ...} (--mountings FILE)'
            )
        return RosbagDataset(p, read_topic_mountings(mountings_path), **options)  # type: ignore[arg-type]
    if options:
        raise ConfigError(f"{p}: options {sorted(options)} apply to bags only")
    folder = p if p.is_dir() else p.parent
    if (folder / "scenes.json").is_file() and (folder / "radar_data.h5").is_file():
        return RadarScenesDataset(folder, mountings_path=mountings_path)
    found = sorted(x.name for x in folder.iterdir())[:8] if folder.is_dir() else []
    raise DataFormatError(
        f"{p}: not a recording this version reads. Expected a RadarScenes sequence folder "
        "(scenes.json and radar_data.h5), a ROS 1 bag (*.bag) or a ROS 2 bag folder (metadata.yaml); "
        f"found {found or 'nothing'}. View-of-Delft folders are not read yet (docs/real_recordings.md)."
    )

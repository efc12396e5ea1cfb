"""RadarScenes sequences as scans: the recorded detections of every radar, never their labels.

Built on :mod:`radar_odom.scenes.radarscenes` (the file layout, the mountings, the odometry).
The detections are read in blocks of consecutive radar frames (``block_frames``), only the
three fields a Doppler odometry needs, so memory stays flat over any length of sequence.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from radar_odom.datasets.base import GroundTruth, Mounting, Scan
from radar_odom.errors import ConfigError
from radar_odom.scenes.radarscenes import RadarScenesSequence, open_sequence, planar_pose_matrices

__all__ = ["RadarScenesDataset"]

_FIELDS = ("range_sc", "azimuth_sc", "vr")


class RadarScenesDataset:
    """A RadarScenes sequence folder as a stream of :class:`~radar_odom.datasets.base.Scan`.

    Parameters
    ----------
    path : path
        The sequence folder (or its ``scenes.json`` / ``radar_data.h5``).
    mountings_path : path, optional
        A ``sensors.json``; default the one beside the sequence folder, else the published
        mountings (:data:`radar_odom.scenes.radarscenes.DEFAULT_MOUNTINGS`).
    block_frames : int
        Radar frames whose detections are read at once.

    Raises
    ------
    DataFormatError
        A file or field is missing or unreadable (the message names it).
    ConfigError
        ``block_frames`` is not a positive integer.
    """

    def __init__(
        self, path: str | os.PathLike[str], mountings_path: str | os.PathLike[str] | None = None,
        block_frames: int = 256,
    ) -> None:
        if isinstance(block_frames, bool) or not isinstance(block_frames, (int, np.integer)) or block_frames < 1:
            raise ConfigError(f"RadarScenesDataset: block_frames must be a positive integer, got {block_frames!r}")
        self.sequence: RadarScenesSequence = open_sequence(Path(path), mountings_path)
        self.name = self.sequence.name
        self.block_frames = int(block_frames)
        self._mountings: dict[int, Mounting] = dict(self.sequence.mountings)

    @property
    def mountings(self) -> Mapping[int, Mounting]:
        """Each radar's mounting by ``sensor_id`` (from ``sensors.json``)."""
        return dict(self._mountings)

    @property
    def start_s(self) -> float:
        """Time of the first radar frame [s]."""
        return float(self.sequence.frames.times_s[0])

    @property
    def stop_s(self) -> float:
        """Time of the last radar frame [s]."""
        return float(self.sequence.frames.times_s[-1])

    def __len__(self) -> int:
        return len(self.sequence.frames)

    def scans(self, start_s: float | None = None, stop_s: float | None = None) -> Iterator[Scan]:
        """Radar frames with ``start_s <= t < stop_s`` in time order, as scans.

        Raises
        ------
        ConfigError
            If ``stop_s <= start_s``.
        """
        frames = self.sequence.frames
        lo = -np.inf if start_s is None else float(start_s)
        hi = np.inf if stop_s is None else float(stop_s)
        if not hi > lo:
            raise ConfigError(f"RadarScenesDataset.scans: expected stop_s > start_s, got {start_s!r}, {stop_s!r}")
        chosen = np.flatnonzero((frames.times_s >= lo) & (frames.times_s < hi))
        for b in range(0, chosen.size, self.block_frames):
            block = chosen[b : b + self.block_frames]
            starts, stops = frames.start[block], frames.stop[block]
            first, last = int(starts.min()), int(stops.max())
            if last - first <= 4 * int(np.sum(stops - starts)) + 1024:  # contiguous enough: one read
                rows = self.sequence.read_detections(_FIELDS, first, last)
                parts = [(rows, int(s) - first, int(e) - first) for s, e in zip(starts, stops)]
            else:
                parts = [(self.sequence.read_detections(_FIELDS, int(s), int(e)), 0, int(e - s)) for s, e in zip(starts, stops)]
            for j, (rows, s, e) in zip(block, parts):
                yield Scan(
                    time_s=float(frames.times_s[j]),
                    sensor_id=int(frames.sensor_id[j]),
                    range_m=rows.range_m[s:e],
                    azimuth_rad=rows.azimuth_rad[s:e],
                    radial_velocity_mps=rows.vr_mps[s:e],
                )

    def ground_truth(self) -> GroundTruth:
        """The recorded odometry: poses (x_seq, y_seq, yaw_seq), forward speed and yaw rate."""
        odo = self.sequence.odometry
        return GroundTruth(
            times_s=np.asarray(odo.times_s, dtype=np.float64),
            poses=planar_pose_matrices(odo.x_m, odo.y_m, odo.yaw_rad),
            forward_speed_mps=np.asarray(odo.vx_mps, dtype=np.float64),
            yaw_rate_radps=np.asarray(odo.yaw_rate_radps, dtype=np.float64),
            source="recorded odometry (RadarScenes)",
        )

"""ROS 1 and ROS 2 bags of radar point clouds (``sensor_msgs/PointCloud2``), read with ``rosbags``.

Each radar is one topic of point clouds in its own frame (x boresight, y left, z up) with a
per-point radial-velocity field; its mounting on the vehicle is given, since a bag's ``/tf``
is often missing or wrong for radars. One message is one scan, stamped with its header's time.
Points with a non-finite coordinate or velocity are kept as NaN and left out by the scan fit.

``rosbags`` (pure Python, no ROS installation) is an optional dependency:
``pip install radar-odom[rosbag]``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from radar_odom.datasets.base import GroundTruth, Mounting, Scan
from radar_odom.errors import ConfigError, DataFormatError

__all__ = ["RosbagDataset", "read_topic_mountings"]

_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
"""sensor_msgs/PointField datatype codes to numpy type codes."""
_STAMP_TOLERANCE_S = 1e-6


def read_topic_mountings(path: str | os.PathLike[str]) -> dict[str, Mounting]:
    """Read ``{"<topic>": {"x": m, "y": m, "yaw": rad}, ...}``: each radar topic's mounting.

    Sensor ids are 1, 2, ... in the file's order.

    Raises
    ------
    DataFormatError
        The file is missing or not such a JSON object (the message names the entry).
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DataFormatError(f"{p}: cannot read the mountings ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{p}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or not doc:
        raise DataFormatError(f'{p}: expected {{"<topic>": {{"x": .., "y": .., "yaw": ..}}, ...}}, got {type(doc).__name__}')
    out = {}
    for k, (topic, entry) in enumerate(doc.items(), start=1):
        if not isinstance(entry, dict) or not {"x", "y", "yaw"} <= set(entry):
            raise DataFormatError(f"{p}: the mounting of {topic!r} needs x, y and yaw, got {entry!r}")
        try:
            out[str(topic)] = Mounting(k, float(entry["x"]), float(entry["y"]), float(entry["yaw"]))
        except (TypeError, ValueError, ConfigError) as exc:
            raise DataFormatError(f"{p}: the mounting of {topic!r}: {exc}") from None
    return out


def _points(msg: Any, fields: tuple[str, str, str, str], where: str) -> NDArray[np.float64]:
    """(n, 4) float64 columns (x, y, z, radial velocity) of a PointCloud2 message."""
    have = {f.name: f for f in msg.fields}
    missing = [f for f in fields if f not in have]
    if missing:
        raise DataFormatError(f"{where}: no point field {missing[0]!r}; the points have {sorted(have)}")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if raw.size < n * step:
        raise DataFormatError(f"{where}: {raw.size} bytes of data for {n} points of {step} bytes")
    endian = ">" if msg.is_bigendian else "<"
    out = np.empty((n, 4))
    rows = raw[: n * step].reshape(n, step) if n else raw[:0].reshape(0, max(step, 1))
    for j, name in enumerate(fields):
        f = have[name]
        code = _POINTFIELD_DTYPES.get(int(f.datatype))
        if code is None:
            raise DataFormatError(f"{where}: point field {name!r} has datatype {f.datatype}, not a number")
        dt = np.dtype(endian + code)
        if int(f.offset) + dt.itemsize > step:
            raise DataFormatError(f"{where}: point field {name!r} lies outside the {step}-byte point")
        out[:, j] = rows[:, int(f.offset) : int(f.offset) + dt.itemsize].copy().view(dt)[:, 0] if n else 0.0
    return out


class RosbagDataset:
    """Radar point clouds of a ROS 1 (``.bag``) or ROS 2 (folder) bag as scans.

    Parameters
    ----------
    path : path
        The bag.
    mountings : mapping
        Topic to :class:`~radar_odom.datasets.base.Mounting` (see :func:`read_topic_mountings`):
        which topics are radars and where each sits on the vehicle.
    velocity_field : str
        The per-point radial velocity's field name (e.g. ``doppler``, ``v_r``, ``velocity``).
    velocity_sign : {1, -1}
        1 when the field is positive for a receding point (the range rate); -1 when positive
        approaching.
    xyz_fields : tuple of str
        The coordinates' field names.
    reference_topic : str, optional
        A ``nav_msgs/Odometry`` topic of the vehicle's reference motion (pose in its world
        frame, twist in the vehicle frame: ``twist.linear.x`` the forward speed,
        ``twist.angular.z`` the yaw rate), for the metrics only; its header stamps must increase.

    Raises
    ------
    DataFormatError
        The bag cannot be opened, a topic is missing or not ``sensor_msgs/PointCloud2``.
    ConfigError
        ``rosbags`` is not installed, or an argument is malformed.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        mountings: Mapping[str, Mounting],
        velocity_field: str = "doppler",
        velocity_sign: int = 1,
        xyz_fields: tuple[str, str, str] = ("x", "y", "z"),
        reference_topic: str | None = None,
    ) -> None:
        try:
            from rosbags.highlevel import AnyReader  # noqa: F401
        except ImportError:  # pragma: no cover - the test extra installs it
            raise ConfigError("reading ROS bags needs the rosbags package: pip install radar-odom[rosbag]") from None
        if velocity_sign not in (1, -1):
            raise ConfigError(f"RosbagDataset: velocity_sign must be 1 or -1, got {velocity_sign!r}")
        if not mountings:
            raise ConfigError("RosbagDataset: expected the mounting of at least one radar topic, got none")
        self.path = Path(path)
        self.name = self.path.stem if self.path.suffix else self.path.name
        self._topics = dict(mountings)
        self._fields = (*xyz_fields, velocity_field)
        self._sign = int(velocity_sign)
        self._reference = reference_topic
        with self._reader() as reader:
            present = {c.topic: c.msgtype for c in reader.connections}
            if reference_topic is not None:
                if reference_topic not in present:
                    raise DataFormatError(f"{self.path}: no reference topic {reference_topic!r}; the bag has {sorted(present)}")
                if present[reference_topic] not in ("nav_msgs/msg/Odometry", "nav_msgs/Odometry"):
                    raise DataFormatError(
                        f"{self.path}: reference topic {reference_topic!r} holds {present[reference_topic]}, "
                        "expected nav_msgs/Odometry"
                    )
            for topic in self._topics:
                if topic not in present:
                    raise DataFormatError(f"{self.path}: no topic {topic!r}; the bag has {sorted(present)}")
                if present[topic] not in ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2"):
                    raise DataFormatError(
                        f"{self.path}: topic {topic!r} holds {present[topic]}, expected sensor_msgs/PointCloud2"
                    )
            self._start_s = reader.start_time * 1e-9
            self._stop_s = reader.end_time * 1e-9

    def _reader(self):  # type: ignore[no-untyped-def]
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as exc:  # rosbags raises its own error types for unreadable bags
            raise DataFormatError(f"{self.path}: not a readable ROS bag ({exc})") from None
        return _Closing(reader)

    @property
    def mountings(self) -> dict[int, Mounting]:
        """Each radar's mounting by sensor id (1, 2, ... in the order the topics were given)."""
        return {m.sensor_id: m for m in self._topics.values()}

    @property
    def start_s(self) -> float:
        """The bag's first message time [s] (its recording clock)."""
        return self._start_s

    @property
    def stop_s(self) -> float:
        """The bag's last message time [s]."""
        return self._stop_s

    def scans(self, start_s: float | None = None, stop_s: float | None = None) -> Iterator[Scan]:
        """Every radar message with ``start_s <= header stamp < stop_s``, in bag order.

        Raises
        ------
        DataFormatError
            A point field is missing or malformed, or the header stamps of the radar messages
            (all topics together) go backwards: the filter needs them in time order.
        """
        lo = -math.inf if start_s is None else float(start_s)
        hi = math.inf if stop_s is None else float(stop_s)
        if not hi > lo:
            raise ConfigError(f"RosbagDataset.scans: expected stop_s > start_s, got {start_s!r}, {stop_s!r}")
        last, last_where = -math.inf, ""
        with self._reader() as reader:
            conns = [c for c in reader.connections if c.topic in self._topics]
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)
                where = f"{self.path}: {conn.topic} message at {stamp:.6f} s"
                if stamp < last - _STAMP_TOLERANCE_S:
                    raise DataFormatError(
                        f"{where} comes after {last_where} ({last:.6f} s): the radar messages' header stamps "
                        "must not go backwards"
                    )
                last, last_where = stamp, f"{conn.topic} at"
                if not lo <= stamp < hi:
                    continue
                pts = _points(msg, self._fields, where)
                xy = np.hypot(pts[:, 0], pts[:, 1])
                yield Scan(
                    time_s=stamp,
                    sensor_id=self._topics[conn.topic].sensor_id,
                    range_m=np.sqrt(xy**2 + pts[:, 2] ** 2),
                    azimuth_rad=np.arctan2(pts[:, 1], pts[:, 0]),
                    radial_velocity_mps=self._sign * pts[:, 3],
                    elevation_rad=np.arctan2(pts[:, 2], xy),
                )

    def ground_truth(self) -> GroundTruth | None:
        """The ``reference_topic``'s motion (None without one): planar poses (x, y and the yaw of
        the orientation), forward speed and yaw rate at its header stamps.

        Raises
        ------
        DataFormatError
            Fewer than 2 messages, or stamps that do not increase.
        """
        if self._reference is None:
            return None
        from radar_odom.scenes.radarscenes import planar_pose_matrices

        rows = []
        with self._reader() as reader:
            conns = [c for c in reader.connections if c.topic == self._reference]
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                q = msg.pose.pose.orientation
                yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
                rows.append((
                    float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec),
                    msg.pose.pose.position.x, msg.pose.pose.position.y, yaw,
                    msg.twist.twist.linear.x, msg.twist.twist.angular.z,
                ))
        table = np.array(rows, dtype=np.float64).reshape(-1, 6)
        if table.shape[0] < 2 or np.any(np.diff(table[:, 0]) <= 0):
            raise DataFormatError(
                f"{self.path}: reference topic {self._reference!r} needs at least 2 messages with increasing "
                f"header stamps, got {table.shape[0]}"
            )
        yaw = np.unwrap(table[:, 3])
        return GroundTruth(
            times_s=table[:, 0], poses=planar_pose_matrices(table[:, 1], table[:, 2], yaw),
            forward_speed_mps=table[:, 4], yaw_rate_radps=table[:, 5],
            source=f"{self._reference} (nav_msgs/Odometry)",
        )


class _Closing:
    """Context manager closing a rosbags reader."""

    def __init__(self, reader: Any) -> None:
        self.reader = reader

    def __enter__(self) -> Any:
        return self.reader

    def __exit__(self, *exc: object) -> None:
        self.reader.close()

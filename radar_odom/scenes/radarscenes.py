"""Loader for RadarScenes sequences: detections, odometry, mountings and the car's ground truth.

Layout read (as in the data set, Schumann et al. 2021)::

    <data>/sensors.json                    mounting of each radar in the car frame (x, y [m], yaw [rad]);
                                           optional: the published defaults are used when it is absent
    <data>/sequence_<n>/radar_data.h5      datasets 'radar_data' (one row per detection) and 'odometry'
    <data>/sequence_<n>/scenes.json        one entry per radar frame: sensor_id, radar_indices [start, end)
                                           into radar_data, odometry_index, odometry_timestamp, prev/next

Units and frames: timestamps in microseconds; car frame x forward, y left, origin at the rear
axle; sensor azimuth 0 at boresight, counter-clockwise; ``vr`` the raw radial velocity
(negative when approaching), ``vr_compensated`` the radial velocity over ground; label 11 is
static. Times in seconds (``*_s``) count from :attr:`RadarScenesSequence.time_origin_us`, the
first odometry timestamp.

**Decision (h5py, not the radar_scenes package).** The data set's helper package pins
``numpy < 1.20`` and ``scipy < 1.6`` and pulls PySide2 (Qt), QDarkStyle and pyqtgraph for its
viewer, none of which install next to this project's numpy 2 / Python 3.11; its
``Sequence.load_sequence_data`` reads every field of every row, including the two 32-byte
string columns (about 100 bytes per detection, 150 MB for 1.5 M detections), and its API hands
out one Python ``Scene`` per radar frame. The format itself is two HDF5 compound datasets and
two JSON files, so reading it with h5py, already a dependency, costs a few lines and lets the
loader read only the fields it needs of only the rows it needs: column reads for the whole
sequence (:meth:`RadarScenesSequence.read_detections`), slice reads per radar frame
(:meth:`RadarScenesSequence.frame_detections`). Nothing is ever turned into a Python object per
detection; the HDF5 file is opened for each read and closed again (no handle is kept).

**Decision (the car's ground truth).** The odometry gives the pose (x_seq, y_seq, yaw_seq)
and the twist (vx, yaw_rate) at its samples. Between samples the car moves with a constant
planar twist, so the pose at any time is a closed-form SE(2) arc, lifted to SE(3) (z = 0, no
pitch or roll). Two ways to pick the segment twists (:data:`TrajectoryMode`):

* ``"odometry"`` (default): the mean of the two samples' (vx, yaw_rate), integrated from the
  first recorded pose. The poses and the twists are then exactly consistent (the twist is the
  derivative of the pose), which a trajectory metric such as RTE over 300 frames needs; the
  poses drift from the recorded ones by the odometry's own error (on sequence 105, over 10 s
  windows, 0.13 % of the distance travelled in the median and 1.04 % at worst, in the sharpest
  curve; 2.4 m over the whole 2.2 km).
* ``"poses"``: the arcs that join consecutive recorded poses exactly (the SE(2) logarithm of
  the relative pose over the interval), so the trajectory passes through every recorded pose;
  the twist then carries the recorded poses' noise (on sequence 105 its forward speed differs
  from vx by 0.15 m/s in the median, and its lateral speed reaches 1.5 m/s), so it is no
  ground truth for a velocity estimator.

References
----------
.. [1] O. Schumann et al., "RadarScenes: A Real-World Radar Point Cloud Data Set for Automotive
   Applications", FUSION 2021, doi:10.5281/zenodo.4559821.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.motion import PiecewiseTwistTrajectory
from radar_odom.radar import RadarConfig

__all__ = [
    "odometry_integration_errors",
    "static_doppler_residuals",
    "STATIC_LABEL",
    "LABEL_NAMES",
    "RADAR_DATA_FIELDS",
    "ODOMETRY_FIELDS",
    "DEFAULT_MOUNTINGS",
    "TrajectoryMode",
    "SensorMounting",
    "Detections",
    "Odometry",
    "RadarFrameIndex",
    "CarTrajectory",
    "RadarScenesSequence",
    "SequenceSummary",
    "open_sequence",
    "read_mountings",
    "planar_pose_matrices",
    "mounted_twists",
    "static_radial_velocity",
    "summarize_sequence",
]

STATIC_LABEL = 11
"""``label_id`` of static detections in RadarScenes; every other label is a moving object."""

LABEL_NAMES: Mapping[int, str] = {
    0: "car",
    1: "large vehicle",
    2: "truck",
    3: "bus",
    4: "train",
    5: "bicycle",
    6: "motorized two-wheeler",
    7: "pedestrian",
    8: "pedestrian group",
    9: "animal",
    10: "other",
    11: "static",
}
"""The data set's semantic labels by ``label_id``."""

RADAR_DATA_FIELDS: Mapping[str, str] = {
    "timestamp": "<u8",
    "sensor_id": "u1",
    "range_sc": "<f4",
    "azimuth_sc": "<f4",
    "rcs": "<f4",
    "vr": "<f4",
    "vr_compensated": "<f4",
    "x_cc": "<f4",
    "y_cc": "<f4",
    "x_seq": "<f4",
    "y_seq": "<f4",
    "uuid": "S32",
    "track_id": "S32",
    "label_id": "u1",
}
"""Fields of the ``radar_data`` dataset and their dtypes in the data set (all but ``uuid`` and
``track_id`` are required by the loader)."""

ODOMETRY_FIELDS: Mapping[str, str] = {
    "timestamp": "<u8",
    "x_seq": "<f4",
    "y_seq": "<f4",
    "yaw_seq": "<f4",
    "vx": "<f4",
    "yaw_rate": "<f4",
}
"""Fields of the ``odometry`` dataset and their dtypes in the data set (all required)."""

_OPTIONAL_RADAR_FIELDS = ("uuid", "track_id")
_DETECTION_COLUMNS: Mapping[str, str] = {
    "timestamp": "timestamp_us",
    "sensor_id": "sensor_id",
    "range_sc": "range_m",
    "azimuth_sc": "azimuth_rad",
    "rcs": "rcs_dbsm",
    "vr": "vr_mps",
    "vr_compensated": "vr_compensated_mps",
    "x_cc": "x_cc_m",
    "y_cc": "y_cc_m",
    "x_seq": "x_seq_m",
    "y_seq": "y_seq_m",
    "label_id": "label_id",
}
"""File field -> :class:`Detections` attribute."""

TrajectoryMode = Literal["odometry", "poses"]
"""How the car's pose between odometry samples is made: ``"odometry"`` integrates the
recorded vx and yaw rate, ``"poses"`` joins the recorded poses (module docstring)."""

_MICRO = 1e-6
_SMALL_ANGLE_RAD = 1e-9


@dataclass(frozen=True)
class SensorMounting:
    """Where a radar sits on the car: position and yaw in the car frame (x forward, y left).

    Raises
    ------
    ConfigError
        If ``x_m``, ``y_m`` or ``yaw_rad`` is not a finite number.
    """

    sensor_id: int
    """The radar's ``sensor_id`` in ``radar_data`` (1-4 on the RadarScenes car)."""
    x_m: float
    """Position along the car's x axis, from the rear axle [m]."""
    y_m: float
    """Position along the car's y axis (left) [m]."""
    yaw_rad: float
    """Boresight direction from the car's x axis, counter-clockwise [rad]."""

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ConfigError(f"SensorMounting.{name} must be a finite number, got {value!r}")

    @property
    def pose(self) -> NDArray[np.float64]:
        """4 x 4 sensor-to-car pose (rotation Rz(yaw), translation (x, y, 0) [m])."""
        return planar_pose_matrices(np.array([self.x_m]), np.array([self.y_m]), np.array([self.yaw_rad]))[0]


DEFAULT_MOUNTINGS: Mapping[int, SensorMounting] = {
    1: SensorMounting(1, 3.663, -0.873, -1.48418552),
    2: SensorMounting(2, 3.86, -0.70, -0.436185662),
    3: SensorMounting(3, 3.86, 0.70, 0.436),
    4: SensorMounting(4, 3.663, 0.873, 1.484),
}
"""The mountings published with the data set (its ``sensors.json`` and the ``radar_scenes``
package's ``RADAR_DEFAULT_MOUNTING``): radars 1 and 4 look right and left, 2 and 3 front-right
and front-left."""


def _readonly(arr: NDArray[Any]) -> NDArray[Any]:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Detections:
    """Columns of radar detections (one row per detection), as read from ``radar_data``.

    Columns that were not read are None. Arrays are read-only.
    """

    timestamp_us: NDArray[np.uint64] | None = None
    """(n,) radar frame timestamp [us]."""
    sensor_id: NDArray[np.uint8] | None = None
    """(n,) radar that made the detection."""
    range_m: NDArray[np.float32] | None = None
    """(n,) range from the sensor [m]."""
    azimuth_rad: NDArray[np.float32] | None = None
    """(n,) azimuth in the sensor frame, 0 at boresight, counter-clockwise [rad]."""
    rcs_dbsm: NDArray[np.float32] | None = None
    """(n,) radar cross-section [dBsm]."""
    vr_mps: NDArray[np.float32] | None = None
    """(n,) raw radial velocity, negative when approaching [m/s]."""
    vr_compensated_mps: NDArray[np.float32] | None = None
    """(n,) radial velocity over ground (ego-motion compensated) [m/s]."""
    x_cc_m: NDArray[np.float32] | None = None
    """(n,) position in the car frame, x forward [m]."""
    y_cc_m: NDArray[np.float32] | None = None
    """(n,) position in the car frame, y left [m]."""
    x_seq_m: NDArray[np.float32] | None = None
    """(n,) position in the sequence frame [m]."""
    y_seq_m: NDArray[np.float32] | None = None
    """(n,) position in the sequence frame [m]."""
    label_id: NDArray[np.uint8] | None = None
    """(n,) semantic label (:data:`LABEL_NAMES`; 11 = static)."""

    def __len__(self) -> int:
        for name in _DETECTION_COLUMNS.values():
            column = getattr(self, name)
            if column is not None:
                return int(column.shape[0])
        return 0

    @property
    def is_static(self) -> NDArray[np.bool_]:
        """(n,) True for static detections (``label_id == 11``).

        Raises :class:`~radar_odom.errors.ConfigError` when ``label_id`` was not read.
        """
        if self.label_id is None:
            raise ConfigError("Detections.is_static needs the column 'label_id', which was not read")
        return self.label_id == STATIC_LABEL

    def subset(self, mask: ArrayLike) -> "Detections":
        """The rows selected by a boolean mask or an index array (a copy).

        Parameters
        ----------
        mask : (n,) bool array or int index array
            Which rows to keep.

        Returns
        -------
        Detections
            The same columns (None where not read), read-only.
        """
        sel = np.asarray(mask)
        return Detections(
            **{
                name: None if getattr(self, name) is None else _readonly(getattr(self, name)[sel])
                for name in _DETECTION_COLUMNS.values()
            }
        )


@dataclass(frozen=True, eq=False)
class Odometry:
    """The car's recorded odometry: pose in the sequence frame and planar twist, per sample."""

    timestamp_us: NDArray[np.uint64]
    """(m,) strictly increasing sample timestamps [us]."""
    times_s: NDArray[np.float64]
    """(m,) the same, in seconds from the sequence's time origin [s]."""
    x_m: NDArray[np.float64]
    """(m,) x_seq of the rear axle [m]."""
    y_m: NDArray[np.float64]
    """(m,) y_seq of the rear axle [m]."""
    yaw_rad: NDArray[np.float64]
    """(m,) yaw_seq, unwrapped (continuous across +-pi) [rad]."""
    vx_mps: NDArray[np.float64]
    """(m,) forward speed [m/s]."""
    yaw_rate_radps: NDArray[np.float64]
    """(m,) yaw rate, counter-clockwise [rad/s]."""

    def __len__(self) -> int:
        return int(self.timestamp_us.shape[0])

    @property
    def distance_m(self) -> float:
        """Distance travelled, the trapezoid integral of ``|vx|`` [m]."""
        speed = np.abs(self.vx_mps)
        return float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(self.times_s)))


@dataclass(frozen=True, eq=False)
class RadarFrameIndex:
    """The radar frames of a sequence (the entries of ``scenes.json``), sorted by time."""

    timestamp_us: NDArray[np.uint64]
    """(k,) frame timestamps [us] (the keys of ``scenes``)."""
    times_s: NDArray[np.float64]
    """(k,) the same, in seconds from the sequence's time origin [s]."""
    sensor_id: NDArray[np.int64]
    """(k,) radar of each frame."""
    start: NDArray[np.int64]
    """(k,) first row of the frame in ``radar_data``."""
    stop: NDArray[np.int64]
    """(k,) one past the last row (``radar_indices`` = [start, stop))."""
    odometry_index: NDArray[np.int64]
    """(k,) odometry sample of the frame."""

    def __len__(self) -> int:
        return int(self.timestamp_us.shape[0])

    def of_sensor(self, sensor_id: int) -> NDArray[np.intp]:
        """Indices of the frames of one radar, in time order.

        Parameters
        ----------
        sensor_id : int
            The radar's ``sensor_id``.

        Returns
        -------
        (j,) int array
            Indices into this index's arrays (empty for an unknown sensor).
        """
        return np.flatnonzero(self.sensor_id == sensor_id)


def planar_pose_matrices(x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike) -> NDArray[np.float64]:
    """(n, 4, 4) SE(3) poses of planar poses (rotation about z by yaw, z = 0).

    Parameters
    ----------
    x_m, y_m : float or (n,) array
        Positions [m].
    yaw_rad : float or (n,) array
        Headings, counter-clockwise from the x axis [rad].

    Returns
    -------
    (n, 4, 4) array
        ``[[Rz(yaw), (x, y, 0)], [0, 1]]``.
    """
    x, y, yaw = (np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (x_m, y_m, yaw_rad))
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((x.size, 4, 4))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
    out[:, 2, 2] = out[:, 3, 3] = 1.0
    out[:, 0, 3], out[:, 1, 3] = x, y
    return out


def _arc_coefficients(phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``a = sin(phi) / phi`` and ``b = (1 - cos(phi)) / phi`` (0 at phi = 0), stable near 0."""
    a = np.sinc(phi / np.pi)
    b = np.sin(phi / 2) * np.sinc(phi / (2 * np.pi))
    return a, b


def _arc(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    yaw: NDArray[np.float64],
    vx: NDArray[np.float64],
    vy: NDArray[np.float64],
    w: NDArray[np.float64],
    dt: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Planar pose after ``dt`` with constant body twist (vx, vy, w) from pose (x, y, yaw).

    The body-frame displacement is ``dt [[a, -b], [b, a]] (vx, vy)`` with ``phi = w dt``,
    ``a = sin(phi) / phi``, ``b = (1 - cos(phi)) / phi`` (the SE(2) exponential).
    """
    a, b = _arc_coefficients(w * dt)
    dx = dt * (a * vx - b * vy)
    dy = dt * (b * vx + a * vy)
    c, s = np.cos(yaw), np.sin(yaw)
    return x + c * dx - s * dy, y + s * dx + c * dy, yaw + w * dt


def _knot_positions(
    x0: float, y0: float, yaw: NDArray[np.float64], vx: NDArray[np.float64], vy: NDArray[np.float64],
    w: NDArray[np.float64], dt: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Knot positions from the first one by summing each constant-twist arc's world chord."""
    zeros = np.zeros_like(dt)
    ex, ey, _ = _arc(zeros, zeros, yaw[:-1], vx, vy, w, dt)
    return x0 + np.concatenate([[0.0], np.cumsum(ex)]), y0 + np.concatenate([[0.0], np.cumsum(ey)])


@dataclass(frozen=True, eq=False)
class CarTrajectory:
    """The car's ground truth at any time: constant planar body twist between odometry samples.

    Segment k runs from ``times_s[k]`` to ``times_s[k + 1]`` with body twist
    ``(vx_mps[k], vy_mps[k], yaw_rate_radps[k])`` from the knot pose k. Outside the samples
    the first and last segments are extended. Poses are SE(2) lifted to SE(3) (z = 0, no
    pitch or roll); twists are ``(vx, vy, 0, 0, 0, yaw_rate)`` in the car frame.
    Use :meth:`RadarScenesSequence.car_trajectory` to make one. The arrays are stored read-only.

    Raises
    ------
    ConfigError
        If ``times_s`` is not strictly increasing with >= 2 entries or another array is not
        finite with the matching shape.
    """

    times_s: NDArray[np.float64]
    """(m,) strictly increasing knot times [s]."""
    x_m: NDArray[np.float64]
    """(m,) knot x [m]."""
    y_m: NDArray[np.float64]
    """(m,) knot y [m]."""
    yaw_rad: NDArray[np.float64]
    """(m,) knot yaw, unwrapped [rad]."""
    vx_mps: NDArray[np.float64]
    """(m - 1,) forward velocity of each segment [m/s]."""
    vy_mps: NDArray[np.float64]
    """(m - 1,) lateral velocity of each segment (zero in ``"odometry"`` mode) [m/s]."""
    yaw_rate_radps: NDArray[np.float64]
    """(m - 1,) yaw rate of each segment [rad/s]."""
    mode: TrajectoryMode = "odometry"
    """How the segment twists were made."""

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=np.float64)
        if times.ndim != 1 or times.size < 2 or np.any(np.diff(times) <= 0):
            raise ConfigError("CarTrajectory.times_s must be strictly increasing with >= 2 entries")
        for name, size in (
            ("x_m", times.size),
            ("y_m", times.size),
            ("yaw_rad", times.size),
            ("vx_mps", times.size - 1),
            ("vy_mps", times.size - 1),
            ("yaw_rate_radps", times.size - 1),
        ):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != (size,) or not np.all(np.isfinite(arr)):
                raise ConfigError(
                    f"CarTrajectory.{name} must be finite with shape ({size},), got {arr.shape}"
                )
            object.__setattr__(self, name, _readonly(arr))
        object.__setattr__(self, "times_s", _readonly(np.array(times)))

    @classmethod
    def from_odometry(cls, odometry: Odometry, mode: TrajectoryMode = "odometry") -> "CarTrajectory":
        """The trajectory of a recorded odometry (see :data:`TrajectoryMode`).

        Parameters
        ----------
        odometry : Odometry
            The recorded samples (knot times).
        mode : {"odometry", "poses"}
            ``"odometry"``: segment twists are the mean of the two samples' (vx, yaw_rate),
            integrated from the first recorded pose; ``"poses"``: the arcs that join
            consecutive recorded poses.

        Returns
        -------
        CarTrajectory

        Raises
        ------
        ConfigError
            If ``mode`` is unknown (or the odometry gives invalid knots).
        """
        t = odometry.times_s
        dt = np.diff(t)
        if mode == "odometry":
            vx = 0.5 * (odometry.vx_mps[1:] + odometry.vx_mps[:-1])
            w = 0.5 * (odometry.yaw_rate_radps[1:] + odometry.yaw_rate_radps[:-1])
            vy = np.zeros_like(vx)
            # Knots by composing the segment arcs: heading by cumulative sum, positions by
            # summing each arc's world-frame chord.
            yaw = odometry.yaw_rad[0] + np.concatenate([[0.0], np.cumsum(w * dt)])
            x, y = _knot_positions(odometry.x_m[0], odometry.y_m[0], yaw, vx, vy, w, dt)
        elif mode == "poses":
            x, y, yaw = odometry.x_m, odometry.y_m, odometry.yaw_rad
            w = np.diff(yaw) / dt
            c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
            gx, gy = np.diff(x), np.diff(y)
            bx, by = c * gx + s * gy, -s * gx + c * gy  # displacement in the body frame of knot k
            a, b = _arc_coefficients(w * dt)
            norm = dt * (a * a + b * b)  # inverse of dt [[a, -b], [b, a]]
            vx, vy = (a * bx + b * by) / norm, (-b * bx + a * by) / norm
        else:
            raise ConfigError(f"CarTrajectory mode must be 'odometry' or 'poses', got {mode!r}")
        return cls(t, x, y, yaw, vx, vy, w, mode)

    def with_side_slip(self, compliance_rad_per_mps2: float) -> "CarTrajectory":
        """The same drive with the rear axle slipping outwards in turns as a real car's does.

        A tyre carries a side force only at a slip angle; at the rear axle that angle grows
        with the lateral acceleration ``a_y = vx wz``: ``beta = D a_y`` (``D`` the rear axle's
        cornering compliance), so each segment's lateral velocity becomes
        ``vy - D vx |vx| wz``. Meant for ``"odometry"`` mode, whose lateral velocity is zero;
        recorded poses (``"poses"`` mode) have the real slip in them already. Forward speed, yaw rate and headings are kept; the positions are
        integrated again from the first knot.

        Parameters
        ----------
        compliance_rad_per_mps2 : float
            ``D`` [rad per m/s^2]; 0 returns the trajectory unchanged.

        Returns
        -------
        CarTrajectory

        Raises
        ------
        ConfigError
            If the compliance is not a finite number.
        """
        d = compliance_rad_per_mps2
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d):
            raise ConfigError(f"CarTrajectory.with_side_slip: expected a finite compliance, got {d!r}")
        if d == 0:
            return self
        vx, w = self.vx_mps, self.yaw_rate_radps
        vy = self.vy_mps - d * vx * np.abs(vx) * w  # reversing, the slip keeps its side
        dt = np.diff(self.times_s)
        x, y = _knot_positions(self.x_m[0], self.y_m[0], self.yaw_rad, vx, vy, w, dt)
        return CarTrajectory(self.times_s, x, y, self.yaw_rad, vx, vy, w, self.mode)

    def segment_index(self, times_s: ArrayLike) -> NDArray[np.intp]:
        """Segment holding each time (clamped to the first and last segment).

        Parameters
        ----------
        times_s : float or (n,) array
            Times [s].

        Returns
        -------
        (n,) int array
            Segment k with ``times_s[k] <= t < times_s[k + 1]``, clamped to [0, m - 2].
        """
        idx = (
            np.searchsorted(self.times_s, np.atleast_1d(np.asarray(times_s, dtype=np.float64)), side="right")
            - 1
        )
        return np.clip(idx, 0, self.times_s.size - 2)

    def planar(
        self, times_s: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(x [m], y [m], yaw [rad]) at the given times, each (n,).

        Parameters
        ----------
        times_s : float or (n,) array
            Times [s]; outside the knots the end segments are extended.

        Returns
        -------
        x, y : (n,) arrays
            Rear-axle position in the sequence frame [m].
        yaw : (n,) array
            Heading, unwrapped [rad].
        """
        t = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
        k = self.segment_index(t)
        return _arc(
            self.x_m[k],
            self.y_m[k],
            self.yaw_rad[k],
            self.vx_mps[k],
            self.vy_mps[k],
            self.yaw_rate_radps[k],
            t - self.times_s[k],
        )

    def poses(self, times_s: ArrayLike) -> NDArray[np.float64]:
        """(n, 4, 4) car-to-world poses at the given times (a :class:`~radar_odom.simulate.PoseSource`).

        Parameters
        ----------
        times_s : float or (n,) array
            Times [s].

        Returns
        -------
        (n, 4, 4) array
            Planar poses lifted to SE(3) (z = 0, translation [m]).
        """
        return planar_pose_matrices(*self.planar(times_s))

    def twists(self, times_s: ArrayLike) -> NDArray[np.float64]:
        """(n, 6) body twists (vx, vy, vz, w_x, w_y, w_z) in the car frame at the given times.

        Parameters
        ----------
        times_s : float or (n,) array
            Times [s].

        Returns
        -------
        (n, 6) array
            ``(vx, vy, 0, 0, 0, yaw_rate)`` [m/s, rad/s] of the segment holding each time.
        """
        k = self.segment_index(times_s)
        out = np.zeros((k.size, 6))
        out[:, 0], out[:, 1], out[:, 5] = self.vx_mps[k], self.vy_mps[k], self.yaw_rate_radps[k]
        return out

    def to_piecewise_twist(self, mount_pose: ArrayLike | None = None) -> PiecewiseTwistTrajectory:
        """The same motion of a body rigidly mounted on the car, as a PiecewiseTwistTrajectory.

        Parameters
        ----------
        mount_pose : (4, 4) array, optional
            Body-to-car pose ``T_m = [[R_m, p_m], [0, 1]]``; identity (the car itself) when None.

        Notes
        -----
        The body's pose is ``T_car(t) T_m``; with a constant car twist ``(v, omega)`` its body
        twist is the adjoint ``v_b = R_m^T (v + omega x p_m)``, ``omega_b = R_m^T omega``.

        Returns
        -------
        PiecewiseTwistTrajectory
            The body's trajectory with the car's knot times.

        Raises
        ------
        ConfigError
            If ``mount_pose`` is not 4 x 4.
        """
        mount = np.eye(4) if mount_pose is None else np.asarray(mount_pose, dtype=np.float64)
        if mount.shape != (4, 4):
            raise ConfigError(f"mount_pose must be 4 x 4, got {mount.shape}")
        twists = mounted_twists(self.twists(self.times_s[:-1]), mount)
        pose0 = self.poses(self.times_s[:1])[0] @ mount
        return PiecewiseTwistTrajectory(self.times_s, twists, pose0)


def mounted_twists(car_twists: ArrayLike, mount_pose: ArrayLike) -> NDArray[np.float64]:
    """Body twists (n, 6) of a body mounted at ``mount_pose`` on a car with body twists (n, 6).

    ``v_b = R_m^T (v + omega x p_m)``, ``omega_b = R_m^T omega`` (the adjoint of ``T_m^-1``).

    Parameters
    ----------
    car_twists : (n, 6) or (6,) array
        Car body twists (v [m/s], omega [rad/s]) in the car frame.
    mount_pose : (4, 4) array
        Body-to-car pose ``T_m = [[R_m, p_m], [0, 1]]``, ``p_m`` in [m].

    Returns
    -------
    (n, 6) array
        The mounted body's twists (v_b [m/s], omega_b [rad/s]) in its own axes.
    """
    xi = np.atleast_2d(np.asarray(car_twists, dtype=np.float64))
    mount = np.asarray(mount_pose, dtype=np.float64)
    rot, p = mount[:3, :3], mount[:3, 3]
    v, w = xi[:, :3], xi[:, 3:]
    return np.concatenate([(v + np.cross(w, p)) @ rot, w @ rot], axis=1)


def static_radial_velocity(
    azimuth_rad: ArrayLike,
    mount_x_m: ArrayLike,
    mount_y_m: ArrayLike,
    mount_yaw_rad: ArrayLike,
    vx_mps: ArrayLike,
    yaw_rate_radps: ArrayLike,
    vy_mps: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Radial velocity a static point shows to a car-mounted radar (negative when approaching).

    All arguments broadcast. The sensor moves in the car frame with
    ``v_s = (vx - w y_m, vy + w x_m)``; a static point in direction ``az + yaw_m`` (car frame)
    shows ``vr = -v_s . (cos(az + yaw_m), sin(az + yaw_m))``, i.e.
    ``vr = -((vx - w y_m) cos(az + yaw_m) + (vy + w x_m) sin(az + yaw_m))``.

    Parameters
    ----------
    azimuth_rad : float or array
        Azimuth in the sensor frame, 0 at boresight, counter-clockwise [rad].
    mount_x_m, mount_y_m : float or array
        Sensor position in the car frame [m].
    mount_yaw_rad : float or array
        Sensor boresight from the car's x axis [rad].
    vx_mps : float or array
        Car forward speed [m/s].
    yaw_rate_radps : float or array
        Car yaw rate w [rad/s].
    vy_mps : float or array
        Car lateral speed [m/s]; 0 on RadarScenes.

    Returns
    -------
    float array, broadcast shape
        Radial velocity [m/s], negative when approaching (RadarScenes' ``vr``).
    """
    psi = np.asarray(azimuth_rad, dtype=np.float64) + np.asarray(mount_yaw_rad, dtype=np.float64)
    w = np.asarray(yaw_rate_radps, dtype=np.float64)
    vsx = np.asarray(vx_mps, dtype=np.float64) - w * np.asarray(mount_y_m, dtype=np.float64)
    vsy = np.asarray(vy_mps, dtype=np.float64) + w * np.asarray(mount_x_m, dtype=np.float64)
    return -(vsx * np.cos(psi) + vsy * np.sin(psi))


def read_mountings(path: str | os.PathLike[str]) -> dict[int, SensorMounting]:
    """Mountings from a ``sensors.json`` (``{"radar_<id>": {"x": .., "y": .., "yaw": ..}}``).

    Parameters
    ----------
    path : str or path-like
        The ``sensors.json`` file; x, y in [m] and yaw in [rad] in the car frame.

    Returns
    -------
    dict of int to SensorMounting
        Mountings by ``sensor_id`` (from ``id``, or from the key ``radar_<id>``).

    Raises
    ------
    DataFormatError
        The file is missing, not JSON, or an entry lacks a field; the message names both.
    """
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, dict) or not data:
        raise DataFormatError(f"{path}: expected an object of radar entries, got {type(data).__name__}")
    out: dict[int, SensorMounting] = {}
    for key, entry in data.items():
        if not isinstance(entry, dict):
            raise DataFormatError(f"{path}: field '{key}' must be an object, got {type(entry).__name__}")
        if "id" in entry:
            sensor_id = entry["id"]
        elif key.startswith("radar_") and key[6:].isdigit():
            sensor_id = int(key[6:])
        else:
            raise DataFormatError(f"{path}: field '{key}' has no 'id' and is not named radar_<id>")
        values = {}
        for name in ("x", "y", "yaw"):
            if name not in entry:
                raise DataFormatError(f"{path}: field '{key}.{name}' is missing")
            value = entry[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise DataFormatError(f"{path}: field '{key}.{name}' must be a finite number, got {value!r}")
            values[name] = float(value)
        if isinstance(sensor_id, bool) or not isinstance(sensor_id, int):
            raise DataFormatError(f"{path}: field '{key}.id' must be an integer, got {sensor_id!r}")
        out[sensor_id] = SensorMounting(sensor_id, values["x"], values["y"], values["yaw"])
    return out


def _load_json(path: Path) -> Any:
    if not path.is_file():
        raise DataFormatError(f"{path}: no such file")
    try:
        with path.open("r", encoding="utf-8") as f:
            return json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(f"{path}: not a readable JSON file ({exc})") from None


@dataclass(frozen=True, eq=False)
class RadarScenesSequence:
    """One RadarScenes sequence on disk: its index, odometry and mountings in memory, its
    detections read lazily. Make one with :func:`open_sequence`.

    The reading methods raise :class:`~radar_odom.errors.DataFormatError` when
    ``radar_data.h5`` has gone missing or is unreadable.
    """

    folder: Path
    """The sequence folder (holds ``radar_data.h5`` and ``scenes.json``)."""
    name: str
    """``sequence_name`` from ``scenes.json`` (the folder name when absent)."""
    n_detections: int
    """Rows of ``radar_data``."""
    odometry: Odometry
    """The recorded odometry."""
    frames: RadarFrameIndex
    """The radar frames (``scenes.json``), sorted by time."""
    mountings: Mapping[int, SensorMounting]
    """Each radar's mounting by ``sensor_id``."""
    mountings_path: Path | None
    """The ``sensors.json`` read, or None when the published defaults are used."""
    time_origin_us: int
    """Timestamp of time 0 of every ``*_s`` time: the first odometry sample [us]."""

    @property
    def h5_path(self) -> Path:
        """``radar_data.h5``."""
        return self.folder / "radar_data.h5"

    @property
    def scenes_path(self) -> Path:
        """``scenes.json``."""
        return self.folder / "scenes.json"

    @property
    def sensor_ids(self) -> tuple[int, ...]:
        """The radars that have frames, sorted."""
        return tuple(int(s) for s in np.unique(self.frames.sensor_id))

    @property
    def start_s(self) -> float:
        """First odometry time (0 by definition) [s]."""
        return float(self.odometry.times_s[0])

    @property
    def stop_s(self) -> float:
        """Last odometry time [s]."""
        return float(self.odometry.times_s[-1])

    @property
    def duration_s(self) -> float:
        """Time covered by the odometry [s]."""
        return self.stop_s - self.start_s

    def to_seconds(self, timestamp_us: ArrayLike) -> NDArray[np.float64]:
        """Timestamps [us] as seconds from :attr:`time_origin_us`.

        Parameters
        ----------
        timestamp_us : int or array
            Timestamps [us].

        Returns
        -------
        float array, shape of ``timestamp_us``
            Times [s] (negative before the first odometry sample).
        """
        ts = np.asarray(timestamp_us)
        return (ts.astype(np.int64) - np.int64(self.time_origin_us)).astype(np.float64) * _MICRO

    def car_trajectory(self, mode: TrajectoryMode = "odometry") -> CarTrajectory:
        """The car's ground-truth pose and twist at any time (module docstring, :data:`TrajectoryMode`).

        Parameters
        ----------
        mode : {"odometry", "poses"}
            How the segment twists are made.

        Returns
        -------
        CarTrajectory

        Raises
        ------
        ConfigError
            If ``mode`` is unknown.
        """
        return CarTrajectory.from_odometry(self.odometry, mode)

    def read_detections(
        self, fields: Sequence[str] | None = None, start: int = 0, stop: int | None = None
    ) -> Detections:
        """Columns of rows ``[start, stop)`` of ``radar_data`` (default: all rows).

        Parameters
        ----------
        fields : sequence of str, optional
            File field names (keys of :data:`RADAR_DATA_FIELDS` except ``uuid`` and
            ``track_id``); default all of them. Only these are read.
        start, stop : int
            Row range ``[start, stop)``; ``stop`` None: to the last row.

        Returns
        -------
        Detections
            The columns read (named as :class:`Detections`' attributes, in the file's units),
            the others None.

        Raises
        ------
        ConfigError
            If a field is unknown or the rows lie outside ``radar_data``.
        DataFormatError
            If ``radar_data.h5`` is missing or unreadable.
        """
        names = [f for f in _DETECTION_COLUMNS] if fields is None else list(fields)
        unknown = [f for f in names if f not in _DETECTION_COLUMNS]
        if unknown or not names:
            raise ConfigError(
                f"read_detections: fields must be among {', '.join(_DETECTION_COLUMNS)}, got {names!r}"
            )
        stop = self.n_detections if stop is None else stop
        if not (0 <= start <= stop <= self.n_detections):
            raise ConfigError(
                f"read_detections: rows [{start}, {stop}) lie outside the {self.n_detections} rows "
                "of radar_data"
            )
        with _open_h5(self.h5_path) as f:
            data = f["radar_data"].fields(names)[start:stop]  # a structured array of these fields only
        return Detections(**{_DETECTION_COLUMNS[n]: _readonly(np.ascontiguousarray(data[n])) for n in names})

    def frame_detections(self, frame: int, fields: Sequence[str] | None = None) -> Detections:
        """The detections of radar frame ``frame`` (an index into :attr:`frames`).

        Parameters
        ----------
        frame : int
            Index into :attr:`frames`, 0 <= frame < len(frames).
        fields : sequence of str, optional
            As :meth:`read_detections`.

        Returns
        -------
        Detections
            The rows ``[frames.start[frame], frames.stop[frame])``.

        Raises
        ------
        ConfigError
            If ``frame`` is out of range or a field is unknown.
        DataFormatError
            If ``radar_data.h5`` is missing or unreadable.
        """
        if not (isinstance(frame, (int, np.integer)) and 0 <= frame < len(self.frames)):
            raise ConfigError(f"frame_detections: frame must be in [0, {len(self.frames)}), got {frame!r}")
        return self.read_detections(fields, int(self.frames.start[frame]), int(self.frames.stop[frame]))

    def detection_times_s(self, detections: Detections) -> NDArray[np.float64]:
        """(n,) time of each detection [s] (needs the ``timestamp`` column).

        Parameters
        ----------
        detections : Detections
            Read with the ``timestamp`` field.

        Returns
        -------
        (n,) array
            Seconds from :attr:`time_origin_us` [s].

        Raises
        ------
        ConfigError
            If the ``timestamp`` column was not read.
        """
        if detections.timestamp_us is None:
            raise ConfigError("detection_times_s needs the column 'timestamp', which was not read")
        return self.to_seconds(detections.timestamp_us)

    def mounting_arrays(
        self, sensor_id: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(x_m, y_m, yaw_rad) of the mounting of each given sensor id, each (n,).

        Parameters
        ----------
        sensor_id : int or (n,) int array
            Sensor ids, e.g. a :class:`Detections` ``sensor_id`` column.

        Returns
        -------
        x_m, y_m : arrays, shape of ``sensor_id``
            Mounting positions in the car frame [m].
        yaw_rad : array, shape of ``sensor_id``
            Boresight directions from the car's x axis [rad].

        Raises
        ------
        DataFormatError
            If a sensor id has no mounting.
        """
        ids = np.asarray(sensor_id, dtype=np.int64)
        table = np.full((int(max(self.mountings)) + 1, 3), np.nan)
        for sid, m in self.mountings.items():
            table[sid] = (m.x_m, m.y_m, m.yaw_rad)
        if ids.size and (ids.min() < 0 or ids.max() >= table.shape[0] or np.isnan(table[ids, 0]).any()):
            missing = sorted(set(np.unique(ids).tolist()) - set(self.mountings))
            raise DataFormatError(
                f"{self.mountings_path or 'default mountings'}: no mounting for sensor(s) {missing}"
            )
        rows = table[ids]
        return rows[..., 0], rows[..., 1], rows[..., 2]


def _open_h5(path: Path):  # type: ignore[no-untyped-def]
    import h5py

    if not path.is_file():
        raise DataFormatError(f"{path}: no such file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DataFormatError(f"{path}: not an HDF5 file ({exc})") from None


def _compound(f: Any, path: Path, name: str, required: Sequence[str]) -> Any:
    import h5py

    if name not in f or not isinstance(f[name], h5py.Dataset):
        raise DataFormatError(f"{path}: dataset '{name}' is missing")
    ds = f[name]
    names = ds.dtype.names or ()
    for field in required:
        if field not in names:
            raise DataFormatError(
                f"{path}: dataset '{name}' has no field '{field}' (fields: {', '.join(names)})"
            )
    if ds.ndim != 1:
        raise DataFormatError(f"{path}: dataset '{name}' must be one-dimensional, got shape {ds.shape}")
    return ds


def _sequence_folder(path: str | os.PathLike[str]) -> Path:
    p = Path(path).expanduser()
    if p.is_file() and p.name in ("scenes.json", "radar_data.h5"):
        p = p.parent
    if not p.is_dir():
        raise DataFormatError(f"{p}: no such sequence folder")
    return p


def _int_field(scenes_path: Path, key: str, entry: Mapping[str, Any], field: str) -> int:
    if field not in entry:
        raise DataFormatError(f"{scenes_path}: field 'scenes[\"{key}\"].{field}' is missing")
    value = entry[field]
    if isinstance(value, bool) or not isinstance(value, int):
        raise DataFormatError(
            f"{scenes_path}: field 'scenes[\"{key}\"].{field}' must be an integer, got {value!r}"
        )
    return value


def open_sequence(
    path: str | os.PathLike[str], mountings_path: str | os.PathLike[str] | None = None
) -> RadarScenesSequence:
    """Open a RadarScenes sequence: read its index, odometry and mountings (not its detections).

    Parameters
    ----------
    path : path
        The sequence folder (or its ``scenes.json`` or ``radar_data.h5``).
    mountings_path : path, optional
        A ``sensors.json`` to use; default the one in the sequence's parent folder (the data
        set's place for it), or :data:`DEFAULT_MOUNTINGS` when there is none.

    Raises
    ------
    DataFormatError
        A file is missing or unreadable, a dataset or field is missing, or a ``scenes.json``
        index lies outside the data; the message names the file and the field.

    Returns
    -------
    RadarScenesSequence
        Its times count from the first odometry timestamp.
    """
    folder = _sequence_folder(path)
    h5_path, scenes_path = folder / "radar_data.h5", folder / "scenes.json"
    required = [f for f in RADAR_DATA_FIELDS if f not in _OPTIONAL_RADAR_FIELDS]
    with _open_h5(h5_path) as f:
        radar = _compound(f, h5_path, "radar_data", required)
        n_detections = int(radar.shape[0])
        odo_ds = _compound(f, h5_path, "odometry", list(ODOMETRY_FIELDS))
        odo = odo_ds[()]
    if odo.shape[0] < 2:
        raise DataFormatError(f"{h5_path}: dataset 'odometry' needs at least 2 samples, got {odo.shape[0]}")
    odo_ts = odo["timestamp"].astype(np.uint64)
    if np.any(np.diff(odo_ts.astype(np.int64)) <= 0):
        raise DataFormatError(f"{h5_path}: field 'odometry.timestamp' must be strictly increasing")
    values = {}
    for name in ("x_seq", "y_seq", "yaw_seq", "vx", "yaw_rate"):
        col = odo[name].astype(np.float64)
        if not np.all(np.isfinite(col)):
            raise DataFormatError(f"{h5_path}: field 'odometry.{name}' holds non-finite values")
        values[name] = col
    origin = int(odo_ts[0])
    times = (odo_ts.astype(np.int64) - origin).astype(np.float64) * _MICRO
    odometry = Odometry(
        _readonly(odo_ts),
        _readonly(times),
        _readonly(values["x_seq"]),
        _readonly(values["y_seq"]),
        _readonly(np.unwrap(values["yaw_seq"])),
        _readonly(values["vx"]),
        _readonly(values["yaw_rate"]),
    )

    doc = _load_json(scenes_path)
    if not isinstance(doc, dict) or "scenes" not in doc:
        raise DataFormatError(f"{scenes_path}: field 'scenes' is missing")
    scenes = doc["scenes"]
    if not isinstance(scenes, dict) or not scenes:
        raise DataFormatError(f"{scenes_path}: field 'scenes' must be a non-empty object of radar frames")
    k = len(scenes)
    ts = np.empty(k, dtype=np.uint64)
    sid, start, stop, odo_idx = (np.empty(k, dtype=np.int64) for _ in range(4))
    for i, (key, entry) in enumerate(scenes.items()):  # one iteration per radar frame
        if not key.isdigit():
            raise DataFormatError(
                f"{scenes_path}: key 'scenes[\"{key}\"]' is not a timestamp in microseconds"
            )
        if not isinstance(entry, dict):
            raise DataFormatError(f"{scenes_path}: field 'scenes[\"{key}\"]' must be an object")
        ts[i] = int(key)
        sid[i] = _int_field(scenes_path, key, entry, "sensor_id")
        odo_idx[i] = _int_field(scenes_path, key, entry, "odometry_index")
        indices = entry.get("radar_indices")
        if (
            not isinstance(indices, list)
            or len(indices) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in indices)
        ):
            raise DataFormatError(
                f"{scenes_path}: field 'scenes[\"{key}\"].radar_indices' must be [start, end], "
                f"got {indices!r}"
            )
        start[i], stop[i] = indices
    bad = np.flatnonzero((start < 0) | (stop < start) | (stop > n_detections))
    if bad.size:
        key = str(ts[bad[0]])
        raise DataFormatError(
            f"{scenes_path}: field 'scenes[\"{key}\"].radar_indices' = "
            f"[{start[bad[0]]}, {stop[bad[0]]}] lies "
            f"outside the {n_detections} rows of radar_data in {h5_path} (expected 0 <= start <= end <= "
            f"{n_detections}; {bad.size} frame(s) affected)"
        )
    bad = np.flatnonzero((odo_idx < 0) | (odo_idx >= len(odometry)))
    if bad.size:
        raise DataFormatError(
            f"{scenes_path}: field 'scenes[\"{ts[bad[0]]}\"].odometry_index' = {odo_idx[bad[0]]} "
            "lies outside the "
            f"{len(odometry)} samples of odometry in {h5_path} ({bad.size} frame(s) affected)"
        )
    order = np.argsort(ts, kind="stable")
    frame_ts = ts[order]
    frames = RadarFrameIndex(
        _readonly(frame_ts),
        _readonly((frame_ts.astype(np.int64) - origin).astype(np.float64) * _MICRO),
        _readonly(sid[order]),
        _readonly(start[order]),
        _readonly(stop[order]),
        _readonly(odo_idx[order]),
    )

    if mountings_path is None:
        candidate = folder.resolve().parent / "sensors.json"
        mountings_path = candidate if candidate.is_file() else None
    if mountings_path is None:
        mountings: Mapping[int, SensorMounting] = dict(DEFAULT_MOUNTINGS)
        used: Path | None = None
    else:
        used = Path(mountings_path)
        mountings = read_mountings(used)
    missing = sorted(set(np.unique(frames.sensor_id).tolist()) - set(mountings))
    if missing:
        raise DataFormatError(
            f"{used or 'default mountings'}: no mounting for sensor(s) {missing} that appear in "
            f"field 'sensor_id' of {scenes_path}"
        )
    name = doc.get("sequence_name") or folder.name
    return RadarScenesSequence(folder, str(name), n_detections, odometry, frames, mountings, used, origin)


@dataclass(frozen=True)
class SequenceSummary:
    """What ``radar-odom scene info`` prints about a sequence."""

    name: str
    """Sequence name."""
    folder: str
    """Sequence folder."""
    mountings: str
    """Where the mountings came from (a sensors.json, or the published defaults)."""
    duration_s: float
    """Time covered by the odometry [s]."""
    n_frames: int
    """Radar frames (entries of scenes.json)."""
    frames_per_sensor: Mapping[int, int]
    """Radar frames of each sensor."""
    n_detections: int
    """Detections (rows of radar_data)."""
    static_share: float
    """Share of detections labelled static."""
    speed_mps: tuple[float, float, float]
    """Minimum, median and maximum forward speed [m/s]."""
    yaw_rate_radps: tuple[float, float]
    """Minimum and maximum yaw rate [rad/s]."""
    distance_m: float
    """Distance travelled [m]."""
    frame_period_s: float
    """Frame period of the virtual radar [s]."""
    n_virtual_frames: int
    """Virtual-radar frames that fit in the drive."""

    def lines(self) -> list[str]:
        """The summary as text lines.

        Returns
        -------
        list of str
            One line per item, label then value with units.
        """
        per_sensor = ", ".join(f"{s}: {n}" for s, n in sorted(self.frames_per_sensor.items()))
        return [
            f"sequence        {self.name}",
            f"folder          {self.folder}",
            f"mountings       {self.mountings}",
            f"duration        {self.duration_s:.2f} s",
            f"radar frames    {self.n_frames} (per sensor {per_sensor})",
            f"detections      {self.n_detections} ({100 * self.static_share:.1f} % static)",
            f"speed           min {self.speed_mps[0]:.2f} / median {self.speed_mps[1]:.2f} / "
            f"max {self.speed_mps[2]:.2f} m/s",
            f"yaw rate        {self.yaw_rate_radps[0]:+.3f} to {self.yaw_rate_radps[1]:+.3f} rad/s "
            f"({np.rad2deg(self.yaw_rate_radps[0]):+.1f} to {np.rad2deg(self.yaw_rate_radps[1]):+.1f} deg/s)",
            f"distance        {self.distance_m:.1f} m",
            f"virtual frames  {self.n_virtual_frames} of {1e3 * self.frame_period_s:.1f} ms",
        ]


def summarize_sequence(sequence: RadarScenesSequence, radar: RadarConfig | None = None) -> SequenceSummary:
    """Duration, frames, detections, speeds and the virtual-radar frames of a sequence.

    Parameters
    ----------
    sequence : RadarScenesSequence
        The sequence (reads its ``label_id`` column).
    radar : RadarConfig, optional
        The virtual radar, for its frame period and chirp time; default Table I.

    Returns
    -------
    SequenceSummary

    Raises
    ------
    DataFormatError
        If ``radar_data.h5`` is missing or unreadable.
    """
    radar = radar or RadarConfig()
    labels = sequence.read_detections(["label_id"]).label_id
    static = float(np.mean(labels == STATIC_LABEL)) if labels is not None and labels.size else 0.0
    ids, counts = np.unique(sequence.frames.sensor_id, return_counts=True)
    odo = sequence.odometry
    usable = sequence.duration_s - radar.chirps_duration_s
    n_virtual = int(np.floor(usable / radar.frame_period_s + 1e-9)) + 1 if usable >= 0 else 0
    return SequenceSummary(
        name=sequence.name,
        folder=str(sequence.folder),
        mountings=str(sequence.mountings_path) if sequence.mountings_path else "published defaults",
        duration_s=sequence.duration_s,
        n_frames=len(sequence.frames),
        frames_per_sensor={int(i): int(c) for i, c in zip(ids, counts, strict=True)},
        n_detections=sequence.n_detections,
        static_share=static,
        speed_mps=(float(odo.vx_mps.min()), float(np.median(odo.vx_mps)), float(odo.vx_mps.max())),
        yaw_rate_radps=(float(odo.yaw_rate_radps.min()), float(odo.yaw_rate_radps.max())),
        distance_m=odo.distance_m,
        frame_period_s=radar.frame_period_s,
        n_virtual_frames=n_virtual,
    )


def odometry_integration_errors(
    sequence: "RadarScenesSequence", window_s: float = 10.0, step_s: float = 1.0
) -> NDArray[np.float64]:
    """Position error of integrated odometry over sliding windows, per distance travelled.

    For each window of ``window_s`` starting every ``step_s``, the pose integrated from vx and
    yaw rate (:meth:`RadarScenesSequence.car_trajectory` ``"odometry"``), anchored at the
    recorded pose at the window's start, is compared with the recorded x_seq, y_seq at its end.

    Parameters
    ----------
    sequence : RadarScenesSequence
        The sequence (only its odometry is used).
    window_s : float
        Window length [s].
    step_s : float
        Time between window starts [s].

    Returns
    -------
    (n_windows,) array
        |end position error| / distance travelled in the window (dimensionless).
    """
    odo = sequence.odometry
    car = sequence.car_trajectory("odometry")
    recorded = planar_pose_matrices(odo.x_m, odo.y_m, odo.yaw_rad)
    integrated = car.poses(odo.times_s)
    errors = []
    for t0 in np.arange(0.0, sequence.duration_s - window_s, step_s):
        i0 = int(np.searchsorted(odo.times_s, t0))
        i1 = int(np.searchsorted(odo.times_s, odo.times_s[i0] + window_s))
        end = recorded[i0] @ np.linalg.inv(integrated[i0]) @ integrated[i1]
        distance = np.sum(np.hypot(np.diff(odo.x_m[i0 : i1 + 1]), np.diff(odo.y_m[i0 : i1 + 1])))
        errors.append(np.hypot(*(end[:2, 3] - recorded[i1][:2, 3])) / distance)
    return np.array(errors)


def static_doppler_residuals(sequence: "RadarScenesSequence", flip_azimuth: bool = False) -> NDArray[np.float64]:
    """Measured minus predicted radial velocity of every static detection [m/s].

    The prediction is the static-scene Doppler model through the loader's mountings and the
    car's twist at each detection's time (:func:`static_radial_velocity`); ``flip_azimuth``
    negates the azimuth, the wrong sign convention, for comparison.

    Parameters
    ----------
    sequence : RadarScenesSequence
        The sequence (reads the columns timestamp, sensor_id, azimuth_sc, vr, label_id).
    flip_azimuth : bool
        Negate the recorded azimuths.

    Returns
    -------
    (n_static,) array
        ``vr - predicted`` of every static detection, in row order [m/s].

    Raises
    ------
    DataFormatError
        If ``radar_data.h5`` is unreadable or a sensor has no mounting.
    """
    det = sequence.read_detections(["timestamp", "sensor_id", "azimuth_sc", "vr", "label_id"])
    twist = sequence.car_trajectory().twists(sequence.detection_times_s(det))
    x, y, yaw = sequence.mounting_arrays(det.sensor_id)
    azimuth = -det.azimuth_rad if flip_azimuth else det.azimuth_rad
    predicted = static_radial_velocity(azimuth, x, y, yaw, twist[:, 0], twist[:, 5])
    return (det.vr_mps - predicted)[det.is_static]

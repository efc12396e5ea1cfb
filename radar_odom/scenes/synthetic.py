"""Built-in scenes that need no download: procedural drives written in the RadarScenes layout.

``scene1`` is a European city street (facades on both sides, parked cars, poles, oncoming
cars, pedestrians), ``scene2`` a campus road (trees, lamp posts, sparse buildings, cyclists,
pedestrians). Each is a drive of 26-30 s with straight parts and turns at 6-14 m/s; four radars
mounted as on the RadarScenes car (:data:`~radar_odom.scenes.radarscenes.DEFAULT_MOUNTINGS`)
"detect" the scene, and the result is written as ``radar_data.h5``, ``scenes.json`` and
``sensors.json`` in exactly the data set's layout and dtypes, to be read back through
:func:`~radar_odom.scenes.radarscenes.open_sequence`: the path that real data takes is the
path the built-in scenes test.

How a scene is made (all from one seeded generator, so the files are the same on every run):

1. The drive: legs of given duration, end speed (linear ramps) and yaw rate (1 s ramps),
   sampled at the odometry rate (50 Hz), rounded to float32 as the file stores them and
   integrated with a constant twist between samples, as the loader's ``"odometry"`` mode does
   (so the loader reproduces the generator's ground truth).
2. The world: objects placed in road coordinates (arc length s along the drive's path, extended
   60 m straight at both ends, and lateral offset l, positive to the left), mapped to the
   plane; static points that would fold over the path in a tight turn, or lie within 2 m of
   it, are removed. Moving objects follow the road at their own speed and offset.
3. Detections: each radar fires every 75 ms (the four interleaved). A frame keeps the points
   within 100 m and +-70 deg of its boresight with a probability falling with range (at
   most 200 of them), and adds measurement noise (range 4 cm, azimuth 0.25 deg, rcs 2 dB,
   radial velocity 5 cm/s). ``vr`` is the point's radial velocity relative to the radar,
   ``vr_compensated`` that minus the static-world Doppler from the frame's odometry sample,
   x_cc, y_cc from the noisy range and azimuth, x_seq, y_seq through the odometry sample's
   pose: the data set's conventions. No occlusion is modelled.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.scenes.radarscenes import (
    DEFAULT_MOUNTINGS,
    ODOMETRY_FIELDS,
    RADAR_DATA_FIELDS,
    STATIC_LABEL,
    CarTrajectory,
    Odometry,
    static_radial_velocity,
)

__all__ = [
    "GENERATOR_VERSION",
    "SceneSource",
    "DriveLeg",
    "SyntheticScene",
    "BUILTIN_SCENES",
    "builtin_scene_path",
    "default_cache_dir",
]

GENERATOR_VERSION = 1
"""Bumped whenever the generator's output changes; part of the cache folder's name."""

_LABEL_CAR, _LABEL_BICYCLE, _LABEL_PEDESTRIAN = 0, 5, 7
_SENSOR_FOV_RAD = math.radians(70.0)
_SENSOR_MAX_RANGE_M = 100.0
_SENSOR_MIN_RANGE_M = 0.5
_PATH_EXTENSION_M = 60.0
_PATH_STEP_M = 0.2
_CLEARANCE_M = 2.0


class SceneSource(Protocol):
    """A scene that can write itself as a RadarScenes-layout sequence."""

    name: str
    """Sequence name (and folder name)."""
    description: str
    """One line for humans."""

    def write(self, folder: Path) -> Path:
        """Write ``folder/<name>/{radar_data.h5, scenes.json}`` and ``folder/sensors.json``;
        return the sequence folder.

        Parameters
        ----------
        folder : Path
            Existing folder to write into.

        Returns
        -------
        Path
            ``folder / name``.
        """
        ...


@dataclass(frozen=True)
class DriveLeg:
    """One part of a drive."""

    duration_s: float
    """Length of the leg [s]."""
    speed_mps: float
    """Speed reached at the end of the leg (linear from the previous leg's) [m/s]."""
    yaw_rate_radps: float = 0.0
    """Yaw rate during the leg (ramped over 1 s at its ends) [rad/s]; 0 for a straight part."""


@dataclass(frozen=True)
class SyntheticScene:
    """A procedural scene and drive (a :class:`SceneSource`).

    Raises
    ------
    ConfigError
        If ``legs`` is empty, a leg has a non-positive duration or speed, or ``layout`` is
        unknown.
    """

    name: str
    """Sequence name (and folder name)."""
    description: str
    """One line for humans."""
    layout: Literal["city", "campus"]
    """Which kind of world is placed along the road."""
    legs: tuple[DriveLeg, ...]
    """The drive."""
    initial_speed_mps: float
    """Speed at time 0 [m/s]."""
    seed: int
    """Seed of everything random in the scene."""
    start_pose: tuple[float, float, float] = (100.0, 50.0, 0.3)
    """(x [m], y [m], yaw [rad]) of the car at time 0 in the sequence frame."""
    odometry_rate_hz: float = 50.0
    """Odometry samples per second."""
    sensor_period_s: float = 0.075
    """Time between two frames of one radar [s]."""
    max_detections_per_frame: int = 200
    """Detections kept per radar frame at most."""
    time_origin_us: int = 1_000_000_000
    """Timestamp of time 0 [us]."""

    def __post_init__(self) -> None:
        if not self.legs:
            raise ConfigError(f"SyntheticScene {self.name!r}: legs must not be empty")
        for leg in self.legs:
            if not (leg.duration_s > 0 and leg.speed_mps > 0):
                raise ConfigError(
                    f"SyntheticScene {self.name!r}: every leg needs duration_s > 0 and speed_mps > 0"
                )
        if self.layout not in ("city", "campus"):
            raise ConfigError(f"SyntheticScene.layout must be 'city' or 'campus', got {self.layout!r}")

    @property
    def duration_s(self) -> float:
        """Length of the drive [s]."""
        return float(sum(leg.duration_s for leg in self.legs))

    def odometry(self) -> Odometry:
        """The drive's odometry samples (float32-rounded as stored, yaw unwrapped).

        Returns
        -------
        Odometry
            Samples at ``odometry_rate_hz`` over :attr:`duration_s`; poses are the integral of
            (vx [m/s], yaw rate [rad/s]) from ``start_pose``.
        """
        dt = 1.0 / self.odometry_rate_hz
        n = int(math.floor(self.duration_s / dt + 1e-9)) + 1
        ts_us = self.time_origin_us + np.round(np.arange(n) * dt * 1e6).astype(np.int64)
        t = (ts_us - self.time_origin_us) * 1e-6
        ends = np.concatenate([[0.0], np.cumsum([leg.duration_s for leg in self.legs])])
        speed = np.interp(t, ends, [self.initial_speed_mps] + [leg.speed_mps for leg in self.legs])
        # Yaw rate: steps per leg smoothed by a 1 s moving average (linear ramps, same turn angle).
        step = np.array([leg.yaw_rate_radps for leg in self.legs])[
            np.clip(np.searchsorted(ends, t, side="right") - 1, 0, len(self.legs) - 1)
        ]
        width = max(1, int(round(1.0 / dt)))
        padded = np.concatenate([np.full(width, step[0]), step, np.full(width, step[-1])])
        smooth = np.convolve(padded, np.ones(width) / width, mode="same")[width:-width]
        vx = speed.astype(np.float32).astype(np.float64)
        w = smooth.astype(np.float32).astype(np.float64)
        x0, y0, yaw0 = (float(np.float32(v)) for v in self.start_pose)
        # The integration uses the first pose and the twists only.
        samples = Odometry(ts_us.astype(np.uint64), t, np.full(n, x0), np.full(n, y0), np.full(n, yaw0), vx, w)
        car = CarTrajectory.from_odometry(samples, "odometry")
        return Odometry(ts_us.astype(np.uint64), t, car.x_m.copy(), car.y_m.copy(), car.yaw_rad.copy(), vx, w)

    def write(self, folder: Path) -> Path:
        """Generate the scene into ``folder/<name>/`` (and ``folder/sensors.json``).

        Parameters
        ----------
        folder : Path
            Existing folder to write into; ``folder/<name>/`` is created.

        Returns
        -------
        Path
            The sequence folder ``folder / name`` (``radar_data.h5``, ``scenes.json``).
        """
        folder = Path(folder)
        rng = np.random.default_rng(self.seed)
        odo = self.odometry()
        car = CarTrajectory.from_odometry(odo, "odometry")
        road = _Road.along(car, odo.times_s)
        static = _place_static(self.layout, road, rng)
        movers = _place_movers(self.layout, road, odo.times_s[-1], rng)
        records, frames = _detect(self, odo, car, road, static, movers, rng)
        seq = folder / self.name
        seq.mkdir(parents=True, exist_ok=True)
        _write_h5(seq / "radar_data.h5", records, odo)
        _write_scenes_json(seq / "scenes.json", self.name, frames)
        _write_json_atomic(
            folder / "sensors.json",
            {
                f"radar_{m.sensor_id}": {"id": m.sensor_id, "x": m.x_m, "y": m.y_m, "yaw": m.yaw_rad}
                for m in DEFAULT_MOUNTINGS.values()
            },
        )
        return seq


# --- the road and the world ------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Road:
    """The drive's path by arc length, extended straight at both ends."""

    s_m: NDArray[np.float64]
    x_m: NDArray[np.float64]
    y_m: NDArray[np.float64]
    heading_rad: NDArray[np.float64]
    ego_s_m: NDArray[np.float64]
    """Arc length of the car at the odometry times."""

    @classmethod
    def along(cls, car: CarTrajectory, times_s: NDArray[np.float64]) -> "_Road":
        t = np.linspace(times_s[0], times_s[-1], max(2, int((times_s[-1] - times_s[0]) / 0.01) + 1))
        x, y, yaw = car.planar(t)
        seg = np.hypot(np.diff(x), np.diff(y))
        s = np.concatenate([[0.0], np.cumsum(seg)])
        ego_s = np.interp(times_s, t, s)
        ext = _PATH_EXTENSION_M
        grid = np.arange(-ext, s[-1] + ext + _PATH_STEP_M, _PATH_STEP_M)
        inside = np.clip(grid, 0.0, s[-1])
        gx, gy, gh = np.interp(inside, s, x), np.interp(inside, s, y), np.interp(inside, s, yaw)
        before, after = grid < 0, grid > s[-1]
        gx[before] += grid[before] * np.cos(yaw[0])
        gy[before] += grid[before] * np.sin(yaw[0])
        gx[after] += (grid[after] - s[-1]) * np.cos(yaw[-1])
        gy[after] += (grid[after] - s[-1]) * np.sin(yaw[-1])
        return cls(grid, gx, gy, gh, ego_s)

    @property
    def length_m(self) -> tuple[float, float]:
        return float(self.s_m[0]), float(self.s_m[-1])

    def to_world(self, s: NDArray[np.float64], lateral: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, 2) world positions of road coordinates (s along the path, lateral to the left)."""
        h = np.interp(s, self.s_m, self.heading_rad)
        return np.stack(
            [
                np.interp(s, self.s_m, self.x_m) - lateral * np.sin(h),
                np.interp(s, self.s_m, self.y_m) + lateral * np.cos(h),
            ],
            axis=1,
        )


@dataclass(frozen=True, eq=False)
class _Static:
    xy_m: NDArray[np.float64]
    rcs_dbsm: NDArray[np.float64]
    p_detect: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class _Movers:
    """Moving objects: each point follows the road at its object's speed and offset."""

    s0_m: NDArray[np.float64]
    lateral_m: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    rcs_dbsm: NDArray[np.float64]
    label: NDArray[np.int64]
    object_id: NDArray[np.int64]
    p_detect: NDArray[np.float64]

    def state(
        self, road: _Road, t_s: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """World positions (n, 2), velocities (n, 2) at t, and which points are on the road."""
        s = self.s0_m + self.speed_mps * t_s
        eps = 0.05
        p0 = road.to_world(s - eps * self.speed_mps, self.lateral_m)
        p1 = road.to_world(s + eps * self.speed_mps, self.lateral_m)
        lo, hi = road.length_m
        return road.to_world(s, self.lateral_m), (p1 - p0) / (2 * eps), (s > lo) & (s < hi)


def _row(s_start: float, s_stop: float, spacing: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """Points every ``spacing`` along s with a little jitter."""
    s = np.arange(s_start, s_stop, spacing)
    return s + rng.uniform(-0.3, 0.3, s.size) * spacing


def _segments(
    s_lo: float, s_hi: float, length: tuple[float, float], gap: tuple[float, float], rng: np.random.Generator
) -> list[tuple[float, float]]:
    """Consecutive [start, stop) segments of random length separated by random gaps."""
    out, s = [], s_lo + rng.uniform(0, gap[1])
    while s < s_hi:
        ln = rng.uniform(*length)
        out.append((s, min(s + ln, s_hi)))
        s += ln + rng.uniform(*gap)
    return out


def _rectangles(
    segs: list[tuple[float, float]], lateral: float, width: float, spacing: float, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Outline points (s, l) of rectangles spanning each segment, centred on ``lateral``."""
    s_all, l_all = [], []
    for a, b in segs:
        along = np.arange(a, b, spacing)
        across = np.arange(-width / 2, width / 2 + 1e-9, spacing)
        s_all += [along, along, np.full(across.size, a), np.full(across.size, b)]
        l_all += [
            np.full(along.size, lateral - width / 2),
            np.full(along.size, lateral + width / 2),
            lateral + across,
            lateral + across,
        ]
    if not s_all:
        return np.zeros(0), np.zeros(0)
    s, lat = np.concatenate(s_all), np.concatenate(l_all)
    return s + rng.normal(0, 0.05, s.size), lat + rng.normal(0, 0.05, s.size)


def _place_static(layout: str, road: _Road, rng: np.random.Generator) -> _Static:
    """Static points in road coordinates, mapped to the plane; folds and the lane removed."""
    lo, hi = road.length_m
    parts: list[tuple[NDArray[np.float64], NDArray[np.float64], float, float, float]] = []

    def add(
        s: NDArray[np.float64], lat: NDArray[np.float64], rcs_mean: float, rcs_sd: float, p: float
    ) -> None:
        parts.append((s, lat, rcs_mean, rcs_sd, p))

    if layout == "city":
        for side, facade, parking, poles in ((-1, 7.5, 2.9, 4.6), (1, 11.0, 6.4, 8.8)):
            for a, b in _segments(lo, hi, (12.0, 35.0), (1.0, 6.0), rng):  # buildings and their gaps
                s = _row(a, b, 0.35, rng)
                add(s, side * facade + rng.normal(0, 0.1, s.size), 4.0, 5.0, 0.6)
                bay = s[rng.random(s.size) < 0.1]  # doorways, balconies, downpipes
                add(bay, side * (facade - 0.4) + rng.normal(0, 0.1, bay.size), 8.0, 4.0, 0.7)
            cars = [seg for seg in _segments(lo, hi, (4.0, 4.8), (0.8, 6.0), rng) if rng.random() < 0.8]
            s, lat = _rectangles(cars, side * parking, 1.8, 0.45, rng)
            add(s, lat, 8.0, 5.0, 0.7)
            s = np.cumsum(rng.uniform(12.0, 25.0, int((hi - lo) / 12.0) + 1)) + lo
            s = s[s < hi]
            add(s, np.full(s.size, side * poles) + rng.normal(0, 0.05, s.size), 6.0, 3.0, 0.8)
    else:
        for side, tree_l, lamp_l, bld_near in ((-1, 6.5, 4.3, (14.0, 25.0)), (1, 10.0, 7.8, (16.0, 28.0))):
            centres = np.cumsum(rng.uniform(7.0, 14.0, int((hi - lo) / 7.0) + 1)) + lo
            centres = centres[centres < hi]
            for c in centres:  # a tree: trunk and canopy points in a disc
                radius = rng.uniform(1.0, 2.0)
                r, a = radius * np.sqrt(rng.random(12)), rng.uniform(0, 2 * np.pi, 12)
                lat0 = side * (tree_l + rng.uniform(-1.0, 1.0))
                add(c + r * np.cos(a), lat0 + r * np.sin(a), -2.0, 5.0, 0.4)
            lamps = np.arange(lo + rng.uniform(0, 30.0), hi, 30.0) + rng.uniform(-2.0, 2.0)
            add(lamps, np.full(lamps.size, side * lamp_l), 7.0, 2.0, 0.8)
            for a, b in _segments(lo, hi, (20.0, 45.0), (25.0, 70.0), rng):  # sparse buildings
                near, depth = rng.uniform(*bld_near), rng.uniform(10.0, 20.0)
                wall = _row(a, b, 0.4, rng)
                add(wall, np.full(wall.size, side * near) + rng.normal(0, 0.1, wall.size), 3.0, 5.0, 0.6)
                across = np.arange(near, near + depth, 0.4)
                for end in (a, b):
                    add(
                        np.full(across.size, end) + rng.normal(0, 0.1, across.size),
                        side * across,
                        3.0,
                        5.0,
                        0.6,
                    )
    s = np.concatenate([p[0] for p in parts])
    lat = np.concatenate([p[1] for p in parts])
    rcs = np.concatenate([rng.normal(p[2], p[3], p[0].size) for p in parts])
    prob = np.concatenate([np.full(p[0].size, p[4]) for p in parts])
    keep = (s > lo) & (s < hi)
    s, lat, rcs, prob = s[keep], lat[keep], rcs[keep], prob[keep]
    xy = road.to_world(s, lat)
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(np.stack([road.x_m, road.y_m], axis=1)).query(xy)
    ok = (dist >= np.abs(lat) - 0.3) & (dist >= _CLEARANCE_M)  # no folds in tight turns, nothing on the lane
    return _Static(xy[ok], rcs[ok], prob[ok])


def _place_movers(layout: str, road: _Road, duration_s: float, rng: np.random.Generator) -> _Movers:
    """Moving objects: (lateral, speed range, count, shape offsets along s, rcs, label)."""
    lo, hi = road.length_m
    car_shape = np.array([-2.1, -1.4, -0.7, 0.0, 0.7, 1.4, 2.1])
    if layout == "city":
        kinds = [
            (3.5, (-12.0, -8.0), 7, car_shape, (10.0, 4.0), _LABEL_CAR, 0.7),  # oncoming cars
            (-5.8, (-1.6, 1.6), 5, np.array([-0.2, 0.2]), (-8.0, 3.0), _LABEL_PEDESTRIAN, 0.5),
            (9.6, (-1.6, 1.6), 5, np.array([-0.2, 0.2]), (-8.0, 3.0), _LABEL_PEDESTRIAN, 0.5),
        ]
    else:
        kinds = [
            (-2.6, (4.0, 6.0), 4, np.array([-0.7, 0.0, 0.7]), (-2.0, 3.0), _LABEL_BICYCLE, 0.6),  # with us
            (
                6.1,
                (-6.0, -4.0),
                4,
                np.array([-0.7, 0.0, 0.7]),
                (-2.0, 3.0),
                _LABEL_BICYCLE,
                0.6,
            ),  # towards us
            (3.5, (-11.0, -8.0), 2, car_shape, (10.0, 4.0), _LABEL_CAR, 0.7),
            (-5.0, (-1.6, 1.6), 3, np.array([-0.2, 0.2]), (-8.0, 3.0), _LABEL_PEDESTRIAN, 0.5),
            (8.5, (-1.6, 1.6), 3, np.array([-0.2, 0.2]), (-8.0, 3.0), _LABEL_PEDESTRIAN, 0.5),
        ]
    cols: dict[str, list[NDArray[np.float64]]] = {k: [] for k in ("s0", "l", "v", "rcs", "label", "id", "p")}
    obj = 0
    for lateral, speeds, count, shape, (rcs_mean, rcs_sd), label, prob in kinds:
        for _ in range(count):
            v = rng.uniform(*speeds)
            # Spread the objects so that the car meets them during the drive.
            ego_s = rng.uniform(road.ego_s_m[0], road.ego_s_m[-1])
            t_meet = rng.uniform(0, duration_s)
            s0 = ego_s - v * t_meet
            cols["s0"].append(s0 + shape)
            cols["l"].append(np.full(shape.size, lateral) + rng.normal(0, 0.1, shape.size))
            cols["v"].append(np.full(shape.size, v))
            cols["rcs"].append(rng.normal(rcs_mean, rcs_sd, shape.size))
            cols["label"].append(np.full(shape.size, label))
            cols["id"].append(np.full(shape.size, obj))
            cols["p"].append(np.full(shape.size, prob))
            obj += 1
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    return _Movers(
        cat["s0"],
        cat["l"],
        cat["v"],
        cat["rcs"],
        cat["label"].astype(np.int64),
        cat["id"].astype(np.int64),
        cat["p"],
    )


# --- detections ------------------------------------------------------------------------------


def _frame_schedule(
    scene: SyntheticScene, stop_s: float, rng: np.random.Generator
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(timestamps [us], sensor ids) of all radar frames, sorted by time."""
    ts, ids = [], []
    for k, sid in enumerate(sorted(DEFAULT_MOUNTINGS)):
        t = np.arange(0.004 + k * scene.sensor_period_s / 4, stop_s, scene.sensor_period_s)
        t = t + rng.uniform(-5e-4, 5e-4, t.size)
        t = t[(t > 0) & (t < stop_s)]
        ts.append(scene.time_origin_us + np.round(t * 1e6).astype(np.int64))
        ids.append(np.full(t.size, sid))
    ts_all, ids_all = np.concatenate(ts), np.concatenate(ids)
    order = np.argsort(ts_all, kind="stable")
    ts_all, ids_all = ts_all[order], ids_all[order]
    if np.any(np.diff(ts_all) <= 0):  # pragma: no cover - the schedule leaves ms between frames
        raise ConfigError(f"SyntheticScene {scene.name!r}: two radar frames share a timestamp")
    return ts_all, ids_all


def _hex32(values: NDArray[np.int64]) -> NDArray[np.bytes_]:
    """Integers as 32-digit hexadecimal byte strings (the copy's uuid convention)."""
    if values.size == 0:
        return np.zeros(0, dtype="S32")
    return np.char.mod("%032x", values).astype("S32")


def _detect(
    scene: SyntheticScene,
    odo: Odometry,
    car: CarTrajectory,
    road: _Road,
    static: _Static,
    movers: _Movers,
    rng: np.random.Generator,
) -> tuple[NDArray[np.void], list[dict[str, int]]]:
    """All radar frames' detections as a radar_data record array, and the frames' index."""
    ts_us, sensor_ids = _frame_schedule(scene, float(odo.times_s[-1]), rng)
    t_all = (ts_us - scene.time_origin_us) * 1e-6
    odo_idx = np.clip(np.searchsorted(odo.times_s, t_all), 1, len(odo) - 1)
    odo_idx -= (t_all - odo.times_s[odo_idx - 1]) < (odo.times_s[odo_idx] - t_all)  # nearest sample
    dtype = np.dtype([(name, code) for name, code in RADAR_DATA_FIELDS.items()])
    chunks: list[NDArray[np.void]] = []
    frames: list[dict[str, int]] = []
    row = 0
    for t, sid, oi in zip(t_all, sensor_ids, odo_idx, strict=True):  # one iteration per radar frame
        m = DEFAULT_MOUNTINGS[int(sid)]
        x, y, yaw = (a[0] for a in car.planar([t]))
        twist = car.twists([t])[0]
        m_xy, m_vel, on_road = movers.state(road, float(t))
        pts = np.concatenate([static.xy_m, m_xy[on_road]])
        vel = np.concatenate([np.zeros_like(static.xy_m), m_vel[on_road]])
        rcs0 = np.concatenate([static.rcs_dbsm, movers.rcs_dbsm[on_road]])
        prob = np.concatenate([static.p_detect, movers.p_detect[on_road]])
        label = np.concatenate([np.full(static.xy_m.shape[0], STATIC_LABEL), movers.label[on_road]])
        obj = np.concatenate([np.full(static.xy_m.shape[0], -1), movers.object_id[on_road]])
        c, s = math.cos(yaw), math.sin(yaw)
        rel_w = pts - (x, y)
        pc = np.stack(
            [c * rel_w[:, 0] + s * rel_w[:, 1], -s * rel_w[:, 0] + c * rel_w[:, 1]], axis=1
        )  # car frame
        rel = pc - (m.x_m, m.y_m)
        rng_m = np.hypot(rel[:, 0], rel[:, 1])
        az = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - m.yaw_rad)))
        fade = np.clip(1.2 - rng_m / 80.0, 0.05, 1.0)
        seen = (
            (rng_m > _SENSOR_MIN_RANGE_M)
            & (rng_m < _SENSOR_MAX_RANGE_M)
            & (np.abs(az) < _SENSOR_FOV_RAD)
            & (rng.random(rng_m.size) < prob * fade)
        )
        idx = np.flatnonzero(seen)
        if idx.size > scene.max_detections_per_frame:
            idx = np.sort(rng.choice(idx, scene.max_detections_per_frame, replace=False))
        n = idx.size
        u = rel[idx] / rng_m[idx, None]
        v_point = np.stack([c * vel[idx, 0] + s * vel[idx, 1], -s * vel[idx, 0] + c * vel[idx, 1]], axis=1)
        v_sensor = np.array([twist[0] - twist[5] * m.y_m, twist[1] + twist[5] * m.x_m])
        vr = np.sum(u * (v_point - v_sensor), axis=1) + rng.normal(0, 0.05, n)
        r_meas = rng_m[idx] + rng.normal(0, 0.04, n)
        az_meas = az[idx] + rng.normal(0, math.radians(0.25), n)
        vr_comp = vr - static_radial_velocity(
            az_meas, m.x_m, m.y_m, m.yaw_rad, odo.vx_mps[oi], odo.yaw_rate_radps[oi]
        )
        x_cc = m.x_m + r_meas * np.cos(az_meas + m.yaw_rad)
        y_cc = m.y_m + r_meas * np.sin(az_meas + m.yaw_rad)
        co, so = math.cos(odo.yaw_rad[oi]), math.sin(odo.yaw_rad[oi])
        rec = np.zeros(n, dtype=dtype)
        rec["timestamp"] = ts_us[len(frames)]
        rec["sensor_id"] = sid
        rec["range_sc"], rec["azimuth_sc"] = r_meas, az_meas
        rec["rcs"] = rcs0[idx] + rng.normal(0, 2.0, n)
        rec["vr"], rec["vr_compensated"] = vr, vr_comp
        rec["x_cc"], rec["y_cc"] = x_cc, y_cc
        rec["x_seq"] = odo.x_m[oi] + co * x_cc - so * y_cc
        rec["y_seq"] = odo.y_m[oi] + so * x_cc + co * y_cc
        rec["uuid"] = _hex32(np.arange(row, row + n))
        moving = obj[idx] >= 0
        rec["track_id"][moving] = _hex32(obj[idx][moving])
        rec["label_id"] = label[idx]
        chunks.append(rec)
        frames.append(
            {
                "timestamp": int(ts_us[len(frames)]),
                "sensor_id": int(sid),
                "start": row,
                "stop": row + n,
                "odometry_index": int(oi),
                "odometry_timestamp": int(odo.timestamp_us[oi]),
            }
        )
        row += n
    return np.concatenate(chunks), frames


# --- files -----------------------------------------------------------------------------------


def _write_h5(path: Path, records: NDArray[np.void], odo: Odometry) -> None:
    import h5py

    odo_rec = np.zeros(len(odo), dtype=np.dtype([(name, code) for name, code in ODOMETRY_FIELDS.items()]))
    odo_rec["timestamp"] = odo.timestamp_us
    odo_rec["x_seq"], odo_rec["y_seq"] = odo.x_m, odo.y_m
    odo_rec["yaw_seq"] = np.angle(np.exp(1j * odo.yaw_rad))  # stored wrapped, as the data set
    odo_rec["vx"], odo_rec["yaw_rate"] = odo.vx_mps, odo.yaw_rate_radps
    with h5py.File(path, "w", track_order=False) as f:
        f.create_dataset("radar_data", data=records, compression="gzip", chunks=True, track_times=False)
        f.create_dataset("odometry", data=odo_rec, compression="gzip", chunks=True, track_times=False)


def _write_scenes_json(path: Path, name: str, frames: list[dict[str, int]]) -> None:
    last_of: dict[int, int] = {}
    prev_same: list[int | None] = []
    for i, fr in enumerate(frames):
        prev_same.append(last_of.get(fr["sensor_id"]))
        last_of[fr["sensor_id"]] = i
    next_same: list[int | None] = [None] * len(frames)
    for i, p in enumerate(prev_same):
        if p is not None:
            next_same[p] = i

    def ts(i: int | None) -> int | None:
        return None if i is None else frames[i]["timestamp"]

    scenes = {}
    for i, fr in enumerate(frames):
        scenes[str(fr["timestamp"])] = {
            "sensor_id": fr["sensor_id"],
            "prev_timestamp": ts(i - 1) if i > 0 else None,
            "next_timestamp": ts(i + 1) if i + 1 < len(frames) else None,
            "prev_timestamp_same_sensor": ts(prev_same[i]),
            "next_timestamp_same_sensor": ts(next_same[i]),
            "odometry_timestamp": fr["odometry_timestamp"],
            "odometry_index": fr["odometry_index"],
            "image_name": f"{fr['timestamp']}.jpg",  # the data set's field; no image exists
            "radar_indices": [fr["start"], fr["stop"]],
        }
    doc = {
        "sequence_name": name,
        "category": "synthetic",
        "first_timestamp": frames[0]["timestamp"],
        "last_timestamp": frames[-1]["timestamp"],
        "scenes": scenes,
    }
    path.write_text(json.dumps(doc), encoding="utf-8")


def _write_json_atomic(path: Path, data: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


# --- the built-in scenes and their cache -----------------------------------------------------

BUILTIN_SCENES: Mapping[str, SceneSource] = {
    "scene1": SyntheticScene(
        name="scene1",
        description=(
            "European city street: facades on both sides, parked cars, poles, oncoming cars, pedestrians"
        ),
        layout="city",
        legs=(
            DriveLeg(5.0, 10.0),
            DriveLeg(2.5, 6.0),
            DriveLeg(4.0, 6.0, 0.39),  # left turn, about 90 deg, radius 15 m
            DriveLeg(5.0, 12.0),
            DriveLeg(3.0, 12.0),
            DriveLeg(4.0, 10.0, -0.2),  # right bend, about 45 deg, radius 50 m
            DriveLeg(4.0, 14.0),
        ),
        initial_speed_mps=10.0,
        seed=1,
    ),
    "scene2": SyntheticScene(
        name="scene2",
        description="Campus road: trees, lamp posts, sparse buildings, cyclists, pedestrians",
        layout="campus",
        legs=(
            DriveLeg(4.0, 8.0),
            DriveLeg(6.0, 8.0, 0.15),  # left bend, about 50 deg
            DriveLeg(5.0, 12.0),
            DriveLeg(5.0, 11.0, -0.18),  # right bend, about 50 deg
            DriveLeg(4.0, 6.0),
            DriveLeg(3.5, 6.0, 0.3),  # left turn, about 60 deg, radius 20 m
            DriveLeg(2.0, 9.0),
        ),
        initial_speed_mps=8.0,
        seed=2,
        start_pose=(-40.0, 200.0, -1.2),
    ),
}
"""The built-in scenes by name."""


def default_cache_dir() -> Path:
    """Where built-in scenes are generated: ``$RADAR_ODOM_CACHE``, else the user's cache folder
    (``$XDG_CACHE_HOME`` or ``~/.cache``) / ``radar_odom``.

    Returns
    -------
    Path
        The folder (not created here).
    """
    env = os.environ.get("RADAR_ODOM_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "radar_odom"


def builtin_scene_path(name: str, cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The sequence folder of a built-in scene, generated into the cache on first use.

    The scene is written into a temporary folder beside its final place and renamed, so two
    processes asking at once never see a half-written scene.

    Parameters
    ----------
    name : str
        A key of :data:`BUILTIN_SCENES`.
    cache_dir : path, optional
        Default :func:`default_cache_dir`. The scenes live in ``<cache_dir>/scenes-v<version>/``.

    Returns
    -------
    Path
        ``<cache_dir>/scenes-v<version>/<name>``, holding ``radar_data.h5`` and ``scenes.json``.

    Raises
    ------
    ConfigError
        If ``name`` is not a built-in scene.
    DataFormatError
        If the cache folder cannot be created.
    """
    if name not in BUILTIN_SCENES:
        raise ConfigError(f"unknown built-in scene {name!r}; built-in: {', '.join(sorted(BUILTIN_SCENES))}")
    root = (
        Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    ) / f"scenes-v{GENERATOR_VERSION}"
    target = root / name
    if (
        (target / "scenes.json").is_file()
        and (target / "radar_data.h5").is_file()
        and (root / "sensors.json").is_file()
    ):
        return target
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{name}."))
    except OSError as exc:
        raise DataFormatError(f"{root}: cannot create the scene cache ({exc})") from None
    try:
        written = BUILTIN_SCENES[name].write(tmp)
        os.replace(tmp / "sensors.json", root / "sensors.json")
        try:
            os.rename(written, target)
        except OSError:
            if not (target / "scenes.json").is_file():  # not a concurrent writer's scene
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target

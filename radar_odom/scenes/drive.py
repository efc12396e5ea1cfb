"""A virtual side-looking radar driven along a recorded drive: scatterers, raw frames, ground truth.

The realistic-scene protocol of the paper (Section IV-B, docs/method.md section 7.2): every radar's
detections of a RadarScenes sequence become point scatterers in the world frame at a fixed
height; one side-looking 8 x 8 radar (Table I) mounted on the car is driven along the recorded
trajectory, and its raw frames are synthesised every frame period by the exact simulator
(:func:`~radar_odom.simulate.simulate_frame`), each with its ground-truth twist.

Frames
------
Car frame: x forward, y left, z up, origin at the rear axle on the ground (RadarScenes). Radar
frame: x boresight, y left, z up (radar_odom). The radar sits at ``T_m = [[R_m, p_m], [0, 1]]``
in the car frame (:class:`VirtualMounting`; default right side, ``R_m = Rz(-90 deg)``, so its
boresight is the car's -y and its y axis the car's forward direction). With the car's body
twist ``(v_car, omega_car)``, ``omega_car = (0, 0, yaw_rate)``, the radar's body twist is

    v_radar = R_m^T (v_car + omega_car x p_m),    omega_radar = R_m^T omega_car

(the adjoint of ``T_m^-1``); on RadarScenes ``v_car = (vx, 0, 0)``, so vz = 0 and there is no
pitch or roll. For the default mounting ``v_radar = (-yaw_rate x_m, vx - yaw_rate y_m, 0)``.

Decisions
---------
* **Moving objects** (``label_id != 11``): kept by default as moving scatterers
  (``ScattererConfig.moving = "moving"``), so the estimator faces the moving targets the paper
  names as its main weakness. A detection measures only the radial velocity over ground along
  the line of sight of the radar that saw it (``vr_compensated``), so its scatterer moves with
  that velocity along that line, and it exists only in virtual frames within
  ``moving_window_s`` of its detection (a detection is a sample of an object at one time, not a
  permanent point). ``"drop"`` removes them (a static world, as the paper's tables assume).
* **Thinning**: a voxel grid (``voxel_m``, default 0.5 m, above the 0.15 m range resolution)
  keeps the strongest static detection (largest rcs, then earliest row) of each voxel, at its
  own measured position; with every point at the same height this is a 2-D grid.
* **Field of view**: azimuth and elevation within +-60 deg of boresight (the 3 dB beam of a
  typical patch array, inside the +-90 deg an 8 x 8 lambda/2 array can tell apart), range from
  1 m (far field, as the Monte Carlo draws) to 40 m (below the 76.8 m unambiguous range; the
  RadarScenes detections beyond a few tens of metres are sparse), and at most the 400
  strongest scatterers per frame, so a Table I frame simulates in about 2 s on one core.
* **Ground truth**: the car's trajectory integrates the odometry's vx and yaw rate with a
  constant twist between samples (:data:`~radar_odom.scenes.radarscenes.TrajectoryMode`), so
  poses and twists agree exactly; the scatterers are placed with the same trajectory (the car's
  pose at each detection's timestamp times its x_cc, y_cc), so the map and the drive are
  consistent even where the odometry drifts from the recorded x_seq, y_seq.
* **Within a frame** (256 chirps, 5.12 ms) the radar moves with a constant twist
  (:class:`~radar_odom.motion.ConstantTwistMotion`) from its pose at the frame's first chirp,
  with the twist of the ground truth at the frame's middle chirp time; that twist is the
  frame's :class:`~radar_odom.frame.Truth`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from radar_odom.array import ArrayGeometry
from radar_odom.errors import ConfigError
from radar_odom.frame import Frame, Truth
from radar_odom.motion import ConstantTwistMotion, PiecewiseTwistTrajectory
from radar_odom.radar import RadarConfig
from radar_odom.scene import Scatterers, amplitude_from_rcs
from radar_odom.scenes.radarscenes import (
    STATIC_LABEL,
    CarTrajectory,
    RadarScenesSequence,
    TrajectoryMode,
    mounted_twists,
)
from radar_odom.simulate import SimulationConfig, simulate_frame

__all__ = [
    "MovingPolicy",
    "VirtualMounting",
    "ScattererConfig",
    "DriveConfig",
    "SceneScatterers",
    "DriveTruth",
    "Drive",
    "build_scatterers",
    "radar_twist_from_car",
]

MovingPolicy = Literal["moving", "drop"]
"""What becomes of detections of moving objects: moving scatterers, or nothing."""

_LOG = logging.getLogger(__name__)

_ROW_CHUNK = 1 << 18
"""Detections transformed and thinned together when the map is built (bounds its memory)."""


def _finite(owner: str, name: str, value: float, positive: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{owner}.{name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{owner}.{name} must be positive, got {value!r}")


@dataclass(frozen=True)
class VirtualMounting:
    """Where the virtual radar sits on the car (car frame: x forward, y left, z up, rear axle).

    Raises
    ------
    ConfigError
        If a field is not a finite number.
    """

    x_m: float = 2.0
    """Position along the car's x axis from the rear axle [m]."""
    y_m: float = -0.9
    """Position along the car's y axis (left positive; -0.9 m is the right side) [m]."""
    z_m: float = 0.5
    """Height above the ground [m]."""
    yaw_rad: float = -math.pi / 2
    """Boresight direction from the car's x axis, counter-clockwise (-pi/2: looking right) [rad]."""

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "z_m", "yaw_rad"):
            _finite("VirtualMounting", name, getattr(self, name))

    @classmethod
    def left(cls) -> "VirtualMounting":
        """The mirror image of the default: left side, looking left.

        Returns
        -------
        VirtualMounting
            x 2.0 m, y +0.9 m, z 0.5 m, yaw +pi/2.
        """
        return cls(2.0, 0.9, 0.5, math.pi / 2)

    @property
    def pose(self) -> NDArray[np.float64]:
        """4 x 4 radar-to-car pose ``T_m`` (rotation Rz(yaw), translation (x, y, z))."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        out = np.eye(4)
        out[:2, :2] = [[c, -s], [s, c]]
        out[:3, 3] = (self.x_m, self.y_m, self.z_m)
        return out


@dataclass(frozen=True)
class ScattererConfig:
    """How detections become scatterers.

    Raises
    ------
    ConfigError
        If a length or time is not finite (or ``voxel_m`` not positive, ``moving_window_s``
        negative), ``moving`` is unknown, or ``rcs_clip_dbsm`` is not an increasing pair.
    """

    height_m: float = 3.0
    """World height of every scatterer (the ground is z = 0) [m]; the paper's 3 m."""
    voxel_m: float = 0.5
    """Edge of the thinning voxels [m]; one static scatterer (the strongest) per voxel."""
    moving: MovingPolicy = "moving"
    """``"moving"``: detections of moving objects become moving scatterers; ``"drop"``: removed."""
    moving_window_s: float = 0.1
    """A moving detection is a scatterer only in frames whose middle lies within half of this
    of its timestamp [s] (a radar sees a moving object every ~75 ms)."""
    rcs_clip_dbsm: tuple[float, float] | None = None
    """Clip the rcs to this interval before making amplitudes [dBsm]; None keeps it as measured."""
    seed: int = 0
    """Seed of the scatterers' random phases."""

    def __post_init__(self) -> None:
        _finite("ScattererConfig", "height_m", self.height_m)
        _finite("ScattererConfig", "voxel_m", self.voxel_m, positive=True)
        _finite("ScattererConfig", "moving_window_s", self.moving_window_s)
        if self.moving_window_s < 0:
            raise ConfigError(f"ScattererConfig.moving_window_s must be >= 0, got {self.moving_window_s!r}")
        if self.moving not in ("moving", "drop"):
            raise ConfigError(f"ScattererConfig.moving must be 'moving' or 'drop', got {self.moving!r}")
        if self.rcs_clip_dbsm is not None:
            lo, hi = self.rcs_clip_dbsm
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConfigError(
                    "ScattererConfig.rcs_clip_dbsm must be (low, high) with low < high, "
                    f"got {self.rcs_clip_dbsm!r}"
                )


@dataclass(frozen=True)
class DriveConfig:
    """The virtual radar, its mounting, field of view and simulation settings.

    Raises
    ------
    ConfigError
        If a field of view is not in (0, 90] deg, the range interval is empty or beyond the
        radar's unambiguous range, ``max_scatterers`` is not positive, ``trajectory`` is
        unknown, or ``array`` is not an :class:`~radar_odom.array.ArrayGeometry`.
    """

    mounting: VirtualMounting = field(default_factory=VirtualMounting)
    """Where the radar sits on the car (default right side, looking right)."""
    radar: RadarConfig = field(default_factory=RadarConfig)
    """Chirp and frame parameters (default Table I; its ``frame_period_s`` spaces the frames)."""
    array: ArrayGeometry | None = None
    """Virtual array; default the 8 x 8 URA at half the wavelength."""
    scatterers: ScattererConfig = field(default_factory=ScattererConfig)
    """How detections become scatterers."""
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    """Noise and accuracy of the simulator (default 20 dB per-sample SNR)."""
    trajectory: TrajectoryMode = "odometry"
    """How the car's ground truth is made from the odometry."""
    side_slip_rad_per_mps2: float = 0.0045
    """The car's rear-axle cornering compliance [rad per m/s^2]: in a turn its rear axle
    slips outwards by this angle per unit lateral acceleration, as a real car's does
    (:meth:`~radar_odom.scenes.radarscenes.CarTrajectory.with_side_slip`); 0.0045 (2.5 deg/g)
    is what ``python evaluation/side_slip_fit.py`` fits on a recorded RadarScenes drive, in
    the 1.5-4.5 deg/g of passenger cars. Odometry records only speed and yaw rate, so without
    it the simulated car would follow the no-slip model exactly; 0 restores that. Applied in
    ``"odometry"`` mode only: the recorded poses of ``"poses"`` mode have the real slip."""
    azimuth_fov_deg: float = 60.0
    """Half-width of the field of view in azimuth [deg]."""
    elevation_fov_deg: float = 60.0
    """Half-width of the field of view in elevation [deg]."""
    min_range_m: float = 1.0
    """Nearest scatterer simulated [m]."""
    max_range_m: float = 40.0
    """Farthest scatterer simulated [m]; at most the radar's unambiguous range."""
    max_scatterers: int = 400
    """Per frame, only the strongest this many scatterers in view are simulated."""
    start_s: float | None = None
    """First frame's start time [s]; default the first odometry sample."""
    stop_s: float | None = None
    """No frame's chirps go past this time [s]; default the last odometry sample."""
    seed: int = 0
    """Seed of the noise; frame k uses ``default_rng([seed, k])``."""

    def __post_init__(self) -> None:
        for name, hi in (("azimuth_fov_deg", 90.0), ("elevation_fov_deg", 90.0)):
            value = getattr(self, name)
            _finite("DriveConfig", name, value, positive=True)
            if value > hi:
                raise ConfigError(f"DriveConfig.{name} must be at most {hi}, got {value!r}")
        _finite("DriveConfig", "min_range_m", self.min_range_m)
        _finite("DriveConfig", "max_range_m", self.max_range_m, positive=True)
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(
                "DriveConfig needs 0 <= min_range_m < max_range_m, "
                f"got {self.min_range_m!r}, {self.max_range_m!r}"
            )
        if self.max_range_m > self.radar.max_range_m:
            raise ConfigError(
                f"DriveConfig.max_range_m = {self.max_range_m} m exceeds the radar's unambiguous range "
                f"{self.radar.max_range_m:.1f} m"
            )
        if (
            isinstance(self.max_scatterers, bool)
            or not isinstance(self.max_scatterers, int)
            or self.max_scatterers < 1
        ):
            raise ConfigError(
                f"DriveConfig.max_scatterers must be a positive integer, got {self.max_scatterers!r}"
            )
        _finite("DriveConfig", "side_slip_rad_per_mps2", self.side_slip_rad_per_mps2)
        if self.trajectory not in ("odometry", "poses"):
            raise ConfigError(
                f"DriveConfig.trajectory must be 'odometry' or 'poses', got {self.trajectory!r}"
            )
        if self.array is not None and not isinstance(self.array, ArrayGeometry):
            raise ConfigError(
                f"DriveConfig.array must be an ArrayGeometry or None, got {type(self.array).__name__}"
            )

    @property
    def array_geometry(self) -> ArrayGeometry:
        """The array, the default URA when :attr:`array` is None."""
        return self.array if self.array is not None else ArrayGeometry.ura(radar=self.radar)


@dataclass(frozen=True, eq=False)
class SceneScatterers:
    """The world's scatterers of a drive: a thinned static map and time-stamped moving points.

    Made by :func:`build_scatterers`; the arrays are stored read-only.
    """

    static_positions_m: NDArray[np.float64]
    """(n, 3) static scatterer positions in the world frame [m]."""
    static_rcs_dbsm: NDArray[np.float64]
    """(n,) their rcs [dBsm] (after clipping)."""
    static_amplitudes: NDArray[np.complex128]
    """(n,) their complex amplitudes (``sqrt(10^(rcs/10))`` with a random phase)."""
    moving_positions_m: NDArray[np.float64]
    """(k, 3) moving scatterers' positions at their detection times [m]."""
    moving_times_s: NDArray[np.float64]
    """(k,) sorted detection times [s]."""
    moving_velocities_mps: NDArray[np.float64]
    """(k, 3) velocities in the world frame [m/s] (radial over ground, along the detecting
    radar's line of sight)."""
    moving_rcs_dbsm: NDArray[np.float64]
    """(k,) rcs [dBsm]."""
    moving_amplitudes: NDArray[np.complex128]
    """(k,) complex amplitudes."""
    n_static_detections: int
    """Static detections before thinning."""
    dropped_non_finite: Mapping[str, int] = field(default_factory=dict)
    """Detections left out because a field they need is NaN or infinite: file field name
    (``rcs``, ``vr_compensated``, ``x_cc``, ``y_cc``) -> number of detections with a
    non-finite value in it (a detection bad in two fields counts in both). Empty when none."""
    n_dropped_non_finite: int = 0
    """Detections left out for non-finite fields, each counted once."""

    def __post_init__(self) -> None:
        for name in (
            "static_positions_m",
            "static_rcs_dbsm",
            "static_amplitudes",
            "moving_positions_m",
            "moving_times_s",
            "moving_velocities_mps",
            "moving_rcs_dbsm",
            "moving_amplitudes",
        ):
            getattr(self, name).setflags(write=False)

    @property
    def n_static(self) -> int:
        """Static scatterers after thinning."""
        return int(self.static_positions_m.shape[0])

    @property
    def n_moving(self) -> int:
        """Moving detections kept."""
        return int(self.moving_positions_m.shape[0])

    def moving_between(self, t0_s: float, t1_s: float) -> slice:
        """Rows of the moving scatterers detected within [t0_s, t1_s].

        Parameters
        ----------
        t0_s, t1_s : float
            Time interval, both ends included [s].

        Returns
        -------
        slice
            Rows of the ``moving_*`` arrays (sorted by time) in the interval.
        """
        lo = int(np.searchsorted(self.moving_times_s, t0_s, side="left"))
        hi = int(np.searchsorted(self.moving_times_s, t1_s, side="right"))
        return slice(lo, hi)


def build_scatterers(
    sequence: RadarScenesSequence, car: CarTrajectory, config: ScattererConfig | None = None
) -> SceneScatterers:
    """Every radar's detections of a sequence as world scatterers (thinned, at a fixed height).

    Parameters
    ----------
    sequence : RadarScenesSequence
        Its ``radar_data`` is read in chunks of rows (columns timestamp, sensor_id, rcs,
        vr_compensated, x_cc, y_cc, label_id).
    car : CarTrajectory
        The car's pose at each detection's time places it: ``p = T_car(t) (x_cc, y_cc)``,
        at height ``config.height_m``.
    config : ScattererConfig, optional
        Height, voxel, moving-object policy, rcs clipping, phase seed.

    Returns
    -------
    SceneScatterers
        The thinned static map and the moving detections (sorted by time) with their
        velocities over ground [m/s] in the world frame.

    Raises
    ------
    DataFormatError
        If ``radar_data.h5`` has become unreadable or a detection's sensor has no mounting.

    Notes
    -----
    Detections with a NaN or infinite rcs, vr_compensated, x_cc or y_cc are left out; their
    number per field is in ``dropped_non_finite`` and logged as a warning (logger
    ``radar_odom.scenes.drive``).
    """
    config = config or ScattererConfig()
    fields = ["timestamp", "sensor_id", "rcs", "vr_compensated", "x_cc", "y_cc", "label_id"]
    static_parts: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]] = []
    moving_parts: list[tuple[NDArray[np.float64], ...]] = []
    n_static = 0
    dropped = dict.fromkeys(_FLOAT_FIELDS, 0)
    n_dropped = 0
    for r0 in range(0, sequence.n_detections, _ROW_CHUNK):
        det = sequence.read_detections(fields, r0, min(r0 + _ROW_CHUNK, sequence.n_detections))
        bad = np.zeros(len(det), dtype=bool)
        for name, column in _FLOAT_FIELDS.items():
            col_bad = ~np.isfinite(getattr(det, column))
            dropped[name] += int(np.count_nonzero(col_bad))
            bad |= col_bad
        if np.any(bad):
            n_dropped += int(np.count_nonzero(bad))
            keep = np.flatnonzero(~bad)
            det = det.subset(keep)
        else:
            keep = None
        times = sequence.detection_times_s(det)
        x, y, yaw = car.planar(times)
        c, s = np.cos(yaw), np.sin(yaw)
        xcc, ycc = det.x_cc_m.astype(np.float64), det.y_cc_m.astype(np.float64)
        world = np.stack(
            [x + c * xcc - s * ycc, y + s * xcc + c * ycc, np.full_like(x, config.height_m)], axis=1
        )
        rcs = det.rcs_dbsm.astype(np.float64)
        if config.rcs_clip_dbsm is not None:
            rcs = np.clip(rcs, *config.rcs_clip_dbsm)
        static = det.label_id == STATIC_LABEL
        n_static += int(np.count_nonzero(static))
        rows = (np.flatnonzero(static) if keep is None else keep[static]) + r0
        static_parts.append(_thin(world[static], rcs[static], rows, config.voxel_m))
        if config.moving == "moving" and not np.all(static):
            moving = ~static
            mx, my, _ = sequence.mounting_arrays(det.sensor_id[moving])
            los = np.stack([xcc[moving] - mx, ycc[moving] - my], axis=1)  # car frame, from the radar
            los /= np.maximum(np.linalg.norm(los, axis=1, keepdims=True), 1e-9)
            cm, sm = c[moving], s[moving]
            vr = det.vr_compensated_mps[moving].astype(np.float64)
            vel = np.stack(
                [
                    vr * (cm * los[:, 0] - sm * los[:, 1]),
                    vr * (sm * los[:, 0] + cm * los[:, 1]),
                    np.zeros_like(vr),
                ],
                axis=1,
            )
            moving_parts.append((world[moving], times[moving], vel, rcs[moving]))
    if static_parts:
        pos, rcs, rows = _thin(
            np.concatenate([p[0] for p in static_parts]),
            np.concatenate([p[1] for p in static_parts]),
            np.concatenate([p[2] for p in static_parts]),
            config.voxel_m,
        )
    else:
        pos, rcs = np.zeros((0, 3)), np.zeros(0)
    if moving_parts:
        m_pos, m_t, m_vel, m_rcs = (np.concatenate([p[i] for p in moving_parts]) for i in range(4))
        order = np.argsort(m_t, kind="stable")
        m_pos, m_t, m_vel, m_rcs = m_pos[order], m_t[order], m_vel[order], m_rcs[order]
    else:
        m_pos, m_t, m_vel, m_rcs = np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    rng = np.random.default_rng(config.seed)
    report = {name: count for name, count in dropped.items() if count}
    if n_dropped:
        _LOG.warning(
            "%s: left out %d of %d detections with non-finite fields (%s)",
            sequence.h5_path,
            n_dropped,
            sequence.n_detections,
            ", ".join(f"{name}: {count}" for name, count in report.items()),
        )
    return SceneScatterers(
        pos,
        rcs,
        amplitude_from_rcs(rcs, rng),
        m_pos,
        m_t,
        m_vel,
        m_rcs,
        amplitude_from_rcs(m_rcs, rng),
        n_static,
        report,
        n_dropped,
    )


_FLOAT_FIELDS = {"rcs": "rcs_dbsm", "vr_compensated": "vr_compensated_mps", "x_cc": "x_cc_m", "y_cc": "y_cc_m"}
"""File fields of radar_data that :func:`build_scatterers` uses as numbers -> Detections attribute."""


def _thin(
    positions: NDArray[np.float64], rcs: NDArray[np.float64], rows: NDArray[np.int64], voxel_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Keep one point per voxel: the largest rcs, then the smallest row (deterministic).

    Applying it to chunks and then to the union of the results gives the same points as
    applying it once to everything.
    """
    if positions.shape[0] == 0:
        return positions, rcs, rows
    keys = np.floor(positions / voxel_m).astype(np.int64)
    order = np.lexsort((rows, -rcs, keys[:, 2], keys[:, 1], keys[:, 0]))
    sorted_keys = keys[order]
    first = np.ones(order.size, dtype=bool)
    first[1:] = np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1)
    keep = np.sort(order[first])
    return positions[keep], rcs[keep], rows[keep]


@dataclass(frozen=True, eq=False)
class DriveTruth:
    """Ground truth of the virtual radar and of the car at the frames of a drive.

    Made by :meth:`Drive.ground_truth`; poses translate in [m].
    """

    times_s: NDArray[np.float64]
    """(N,) start time of each frame (its first chirp) [s]."""
    radar_poses: NDArray[np.float64]
    """(N, 4, 4) radar-to-world poses at the frame starts."""
    radar_twists: NDArray[np.float64]
    """(N, 6) radar body twists (vx, vy, vz, w_x, w_y, w_z) at the frame middles (each
    frame's Truth), in radar axes [m/s, rad/s]."""
    car_poses: NDArray[np.float64]
    """(N, 4, 4) car-to-world poses (rear axle) at the frame starts."""
    car_twists: NDArray[np.float64]
    """(N, 6) car body twists (vx, vy, 0, 0, 0, yaw_rate) at the frame middles, in car axes
    [m/s, rad/s]."""


@dataclass(frozen=True, eq=False)
class Drive:
    """A virtual radar along a recorded drive; its raw frames are made lazily, one at a time.

    Make one with :meth:`from_sequence` (or :func:`radar_odom.scenes.open_drive`). Frame k
    starts at ``frame_times_s[k]``; :meth:`frames` yields them in order without keeping them.
    ``len(drive)`` is the number of frames. Methods taking a frame index ``k`` raise
    :class:`~radar_odom.errors.ConfigError` when it is not an integer in [0, N).
    """

    sequence: RadarScenesSequence
    """The recorded sequence."""
    config: DriveConfig
    """Virtual radar and simulation settings."""
    car: CarTrajectory
    """The car's ground truth at any time."""
    radar_trajectory: PiecewiseTwistTrajectory
    """The virtual radar's ground truth at any time (the car's, through the mounting)."""
    scatterers: SceneScatterers
    """The world's scatterers."""
    frame_times_s: NDArray[np.float64]
    """(N,) start time of each frame [s]."""
    _tree: Any = field(init=False, repr=False, default=None)
    """k-d tree over the static scatterers' (x, y), for the per-frame range query."""

    def __post_init__(self) -> None:
        from scipy.spatial import cKDTree

        if self.scatterers.n_static:
            object.__setattr__(self, "_tree", cKDTree(self.scatterers.static_positions_m[:, :2]))

    @classmethod
    def from_sequence(cls, sequence: RadarScenesSequence, config: DriveConfig | None = None) -> "Drive":
        """Build the drive: trajectories, the scatterer map (reads the detections once), frame times.

        Parameters
        ----------
        sequence : RadarScenesSequence
            The recorded sequence.
        config : DriveConfig, optional
            Settings; default :class:`DriveConfig()`.

        Returns
        -------
        Drive
            Frames every ``radar.frame_period_s`` from ``start_s`` (clamped to the odometry)
            while a frame's chirps end before ``stop_s``.

        Raises
        ------
        DataFormatError
            From reading the sequence's detections (see :func:`build_scatterers`).
        """
        config = config or DriveConfig()
        recorded = sequence.car_trajectory(config.trajectory)
        # The detections were made from the recorded poses: they place the scatterers; the
        # virtual car then drives with its tyres' side slip.
        scat = build_scatterers(sequence, recorded, config.scatterers)
        # Recorded poses ("poses" mode) have the real slip in them already.
        car = recorded.with_side_slip(config.side_slip_rad_per_mps2) if config.trajectory == "odometry" else recorded
        radar_traj = car.to_piecewise_twist(config.mounting.pose)
        start = sequence.start_s if config.start_s is None else max(float(config.start_s), sequence.start_s)
        stop = sequence.stop_s if config.stop_s is None else min(float(config.stop_s), sequence.stop_s)
        radar = config.radar
        usable = stop - start - radar.chirps_duration_s
        n = int(np.floor(usable / radar.frame_period_s + 1e-9)) + 1 if usable >= 0 else 0
        times = start + np.arange(n) * radar.frame_period_s
        times.setflags(write=False)
        return cls(sequence, config, car, radar_traj, scat, times)

    def __len__(self) -> int:
        return int(self.frame_times_s.size)

    @property
    def n_frames(self) -> int:
        """Number of frames that fit in the drive."""
        return len(self)

    def _check(self, k: int) -> int:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < len(self):
            raise ConfigError(f"frame index must be in [0, {len(self)}), got {k!r}")
        return int(k)

    def mid_time_s(self, k: int) -> float:
        """Time of the middle of frame k's chirps [s] (where its truth twist is taken).

        Parameters
        ----------
        k : int
            Frame index, 0 <= k < N.

        Returns
        -------
        float
            ``frame_times_s[k] + n_chirps * pri_s / 2`` [s].

        Raises
        ------
        ConfigError
            If ``k`` is not a valid frame index.
        """
        return float(self.frame_times_s[self._check(k)] + 0.5 * self.config.radar.chirps_duration_s)

    def motion(self, k: int) -> ConstantTwistMotion:
        """Frame k's radar motion: constant twist (the truth at mid-frame) from its start pose.

        Parameters
        ----------
        k : int
            Frame index, 0 <= k < N.

        Returns
        -------
        ConstantTwistMotion
            Velocity [m/s] and angular velocity [rad/s] in radar axes, from the radar-to-world
            pose at ``frame_times_s[k]``.

        Raises
        ------
        ConfigError
            If ``k`` is not a valid frame index.
        """
        t0 = float(self.frame_times_s[self._check(k)])
        pose0 = self.radar_trajectory.poses([t0])[0]
        twist = self.radar_trajectory.twist_at([self.mid_time_s(k)])[0]
        return ConstantTwistMotion(twist[:3], twist[3:], pose0, t0)

    def truth(self, k: int) -> Truth:
        """Frame k's ground truth: the radar's body twist at mid-frame, in radar axes.

        Parameters
        ----------
        k : int
            Frame index, 0 <= k < N.

        Returns
        -------
        Truth
            Velocity [m/s] and angular velocity [rad/s].

        Raises
        ------
        ConfigError
            If ``k`` is not a valid frame index.
        """
        twist = self.radar_trajectory.twist_at([self.mid_time_s(k)])[0]
        return Truth(twist[:3], twist[3:])

    def frame_scatterers(self, k: int, motion: ConstantTwistMotion | None = None) -> Scatterers:
        """The scatterers that frame k simulates: those in view at mid-frame, the strongest ones.

        In view: range in [min_range_m, max_range_m] and azimuth, elevation within the field of
        view, in the radar frame at the frame's middle time. Moving scatterers detected within
        half of ``moving_window_s`` of that time are included, moved to it. Returns scatterers
        with ``reference_time_s`` = the frame's middle time: the ``max_scatterers`` largest rcs
        among those in view (ties: the first in the map), in map order.

        Parameters
        ----------
        k : int
            Frame index, 0 <= k < N.
        motion : ConstantTwistMotion, optional
            The frame's radar motion; default :meth:`motion` of ``k``.

        Returns
        -------
        Scatterers
            World-frame positions [m] at the frame's middle time, amplitudes and velocities
            [m/s] (zero for static ones).

        Raises
        ------
        ConfigError
            If ``k`` is not a valid frame index.
        """
        cfg = self.config
        motion = motion or self.motion(k)
        t_mid = self.mid_time_s(k)
        pose = motion.poses([t_mid])[0]
        scat = self.scatterers
        if self._tree is not None:
            near = np.sort(
                np.asarray(self._tree.query_ball_point(pose[:2, 3], cfg.max_range_m), dtype=np.int64)
            )
        else:
            near = np.zeros(0, dtype=np.int64)
        half = 0.5 * cfg.scatterers.moving_window_s
        rows = scat.moving_between(t_mid - half, t_mid + half)
        m_vel = scat.moving_velocities_mps[rows]
        m_pos = scat.moving_positions_m[rows] + m_vel * (t_mid - scat.moving_times_s[rows])[:, None]
        pos = np.concatenate([scat.static_positions_m[near], m_pos])
        vel = np.concatenate([np.zeros((near.size, 3)), m_vel])
        rcs = np.concatenate([scat.static_rcs_dbsm[near], scat.moving_rcs_dbsm[rows]])
        amp = np.concatenate([scat.static_amplitudes[near], scat.moving_amplitudes[rows]])
        local = (pos - pose[:3, 3]) @ pose[:3, :3]  # R^T (p - t), radar frame
        rng_m = np.linalg.norm(local, axis=1)
        az = np.arctan2(local[:, 1], local[:, 0])
        el = np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1]))
        view = (
            (rng_m >= cfg.min_range_m)
            & (rng_m <= cfg.max_range_m)
            & (np.abs(az) <= np.deg2rad(cfg.azimuth_fov_deg))
            & (np.abs(el) <= np.deg2rad(cfg.elevation_fov_deg))
        )
        idx = np.flatnonzero(view)
        idx = idx[np.argsort(-rcs[idx], kind="stable")[: cfg.max_scatterers]]
        idx.sort()
        return Scatterers(pos[idx], amp[idx], vel[idx], t_mid)

    def frame(self, k: int, progress: bool = False) -> Frame:
        """Simulate raw frame k (cube, radar, array, start time, truth).

        Parameters
        ----------
        k : int
            Frame index, 0 <= k < N.
        progress : bool
            Show the simulator's progress bar.

        Returns
        -------
        Frame
            Cube (n_virtual, n_chirps, n_samples) from :func:`~radar_odom.simulate.simulate_frame`
            with noise from ``default_rng([seed, k])``; its truth is :meth:`truth` of ``k``.

        Raises
        ------
        ConfigError
            If ``k`` is not a valid frame index.
        """
        motion = self.motion(k)
        truth = Truth(motion.velocity_mps, motion.angular_velocity_radps)
        return simulate_frame(
            self.frame_scatterers(k, motion),
            motion,
            self.config.radar,
            self.config.array_geometry,
            start_time_s=float(self.frame_times_s[k]),
            config=self.config.simulation,
            rng=np.random.default_rng([self.config.seed, int(k)]),
            truth=truth,
            progress=progress,
        )

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Frames ``start`` to ``stop - 1`` (default: to the end), made one at a time as iterated.

        Parameters
        ----------
        start : int
            First frame index (>= 0).
        stop : int, optional
            One past the last frame index, clamped to N; default N.

        Returns
        -------
        iterator of Frame
            Lazily simulated frames (see :meth:`frame`), none kept.

        Raises
        ------
        ConfigError
            If ``start`` is not a non-negative integer (raised at the call, not on iteration).
        """
        stop = len(self) if stop is None else min(int(stop), len(self))
        if isinstance(start, bool) or not isinstance(start, (int, np.integer)) or start < 0:
            raise ConfigError(f"frames: start must be a non-negative integer, got {start!r}")
        return (self.frame(k) for k in range(int(start), stop))

    def ground_truth(self) -> DriveTruth:
        """Poses at the frame starts and twists at the frame middles, of the radar and of the car.

        Returns
        -------
        DriveTruth
            (N,) frame times [s], (N, 4, 4) poses and (N, 6) twists [m/s, rad/s]; empty
            arrays for a drive without frames.
        """
        t0 = self.frame_times_s
        t_mid = t0 + 0.5 * self.config.radar.chirps_duration_s
        if t0.size == 0:
            empty = np.zeros((0, 4, 4))
            return DriveTruth(t0, empty, np.zeros((0, 6)), empty, np.zeros((0, 6)))
        car_twists = self.car.twists(t_mid)
        return DriveTruth(
            t0,
            self.radar_trajectory.poses(t0),
            self.radar_trajectory.twist_at(t_mid),
            self.car.poses(t0),
            car_twists,
        )


def radar_twist_from_car(
    vx_mps: float, yaw_rate_radps: float, mounting: VirtualMounting | None = None, vy_mps: float = 0.0
) -> NDArray[np.float64]:
    """(6,) body twist of the virtual radar for a car moving with (vx, vy, yaw rate).

    ``v_radar = R_m^T (v_car + omega_car x p_m)``, ``omega_radar = R_m^T omega_car`` with
    ``v_car = (vx, vy, 0)`` and ``omega_car = (0, 0, yaw_rate)``.

    Parameters
    ----------
    vx_mps : float
        The car's forward speed [m/s].
    yaw_rate_radps : float
        The car's yaw rate, counter-clockwise [rad/s].
    mounting : VirtualMounting, optional
        Where the radar sits; default :class:`VirtualMounting()` (right side, looking right).
    vy_mps : float
        The car's lateral velocity at the rear axle (side slip) [m/s].

    Returns
    -------
    (6,) array
        (vx, vy, vz [m/s], w_x, w_y, w_z [rad/s]) of the radar in its own axes.
    """
    mounting = mounting or VirtualMounting()
    return mounted_twists(np.array([[vx_mps, vy_mps, 0, 0, 0, yaw_rate_radps]], dtype=np.float64), mounting.pose)[
        0
    ]

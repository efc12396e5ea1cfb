"""A RadarScenes-layout recording of detections simulated from a known planar drive (for tests).

The car slips outwards in turns at its rear axle as the fusion's stated passenger car does
(:data:`COMPLIANCE`). Four radars mounted as the RadarScenes car's; each sees static points
spread over its field of view, whose radial velocities follow the static Doppler model with Gaussian noise, plus a
share of moving points with random radial velocities. The odometry holds the true forward
speed and yaw rate, sampled at 50 Hz, and the poses integrated from them; its time stamps
can be offset from the radars' by ``reference_lag_s``.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from radar_odom.fusion.base import VehicleModel
from radar_odom.scenes.radarscenes import DEFAULT_MOUNTINGS, ODOMETRY_FIELDS, RADAR_DATA_FIELDS, STATIC_LABEL, static_radial_velocity

ORIGIN_US = 1_000_000


COMPLIANCE = VehicleModel().slip_compliance_rad_per_mps2
"""The simulated car's rear-axle cornering compliance: the fusion's stated passenger car."""


def speed(t):
    return 15.0 + 2.0 * np.sin(2 * np.pi * t / 20.0)


def yaw_rate(t):
    return 0.08 * np.sin(2 * np.pi * t / 12.0)


def lateral_speed(t):
    """The rear axle's outward slip in turns, ``-D vx |vx| wz``."""
    return -COMPLIANCE * speed(t) * np.abs(speed(t)) * yaw_rate(t)


def truth_poses(t: np.ndarray, dt: float = 1e-3) -> np.ndarray:
    """(n, 3) planar poses (x, y, yaw) of the drive at times t (fine midpoint integration from 0)."""
    grid = np.arange(0.0, float(np.max(t)) + 2 * dt, dt)
    mid = grid[:-1] + dt / 2
    yaw = np.concatenate([[0.0], np.cumsum(yaw_rate(mid) * dt)])
    heading = yaw[:-1] + yaw_rate(grid[:-1]) * dt / 2
    vx, vy = speed(mid), lateral_speed(mid)
    x = np.concatenate([[0.0], np.cumsum((vx * np.cos(heading) - vy * np.sin(heading)) * dt)])
    y = np.concatenate([[0.0], np.cumsum((vx * np.sin(heading) + vy * np.cos(heading)) * dt)])
    return np.column_stack([np.interp(t, grid, x), np.interp(t, grid, y), np.interp(t, grid, yaw)])


def _world(rng: np.random.Generator, duration_s: float, n: int) -> np.ndarray:
    """(n, 2) static scatterers 4-40 m either side of the drive's path."""
    along = rng.uniform(-5.0, duration_s + 5.0, n)
    path = truth_poses(np.clip(along, 0.0, duration_s))
    side = rng.choice([-1.0, 1.0], n) * rng.uniform(4.0, 40.0, n)
    ahead = np.where(along < 0, along * 15.0, np.where(along > duration_s, (along - duration_s) * 15.0, 0.0))
    c, s = np.cos(path[:, 2]), np.sin(path[:, 2])
    return np.column_stack([path[:, 0] + c * ahead - s * side, path[:, 1] + s * ahead + c * side])


def _world_scan(rng, world, t, sid, m, actual_yaw, noise_mps, points_per_scan, moving_share,
                azimuth_noise_rad, range_noise_m, detection_probability):
    """One radar's detections of the static world at time t, plus moving points."""
    x, y, yaw = truth_poses(np.array([t]))[0]
    c, s = np.cos(yaw), np.sin(yaw)
    pos = np.array([x + c * m.x_m - s * m.y_m, y + s * m.x_m + c * m.y_m])
    heading = yaw + actual_yaw
    rel = world - pos
    ch, sh = np.cos(heading), np.sin(heading)
    px, py = ch * rel[:, 0] + sh * rel[:, 1], -sh * rel[:, 0] + ch * rel[:, 1]
    rng_m, az = np.hypot(px, py), np.arctan2(py, px)
    seen = (rng_m > 3.0) & (rng_m < 60.0) & (np.abs(az) < 1.0) & (rng.random(az.size) < detection_probability)
    rng_m, az = rng_m[seen], az[seen]
    vr = static_radial_velocity(az, m.x_m, m.y_m, actual_yaw, speed(t), yaw_rate(t), lateral_speed(t))
    vr = vr + rng.normal(0.0, noise_mps, az.size)
    rng_m = rng_m + rng.normal(0.0, range_noise_m, az.size)
    az = az + rng.normal(0.0, azimuth_noise_rad, az.size)
    n_moving = int(round(points_per_scan * moving_share))
    az = np.concatenate([az, rng.uniform(-1.0, 1.0, n_moving)])
    rng_m = np.concatenate([rng_m, rng.uniform(3.0, 60.0, n_moving)])
    vr = np.concatenate([vr, rng.uniform(-15.0, 15.0, n_moving)])
    moving = np.arange(az.size) >= az.size - n_moving
    return (t, sid, rng_m, az, vr, moving)


def write_recording(
    root: Path,
    duration_s: float = 20.0,
    seed: int = 0,
    noise_mps: float = 0.05,
    moving_share: float = 0.2,
    reference_lag_s: float = 0.0,
    points_per_scan: int = 80,
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    mounting_yaw_errors_rad: dict[int, float] | None = None,
    world_points: int = 0,
    azimuth_noise_rad: float = 0.003,
    range_noise_m: float = 0.05,
    detection_probability: float = 0.7,
) -> Path:
    """Write ``root/sequence_1`` (and ``root/sensors.json``); returns the sequence folder.

    ``world_points`` > 0: the static detections are fixed scatterers of a world along the drive
    (that many, 4-40 m either side of the path), each seen within 3-60 m and +-1 rad of a
    radar's boresight with ``detection_probability`` per scan and the given range and azimuth
    noise, so that consecutive scans can be registered; ``points_per_scan`` times the moving
    share of moving points are added. 0: every scan draws its static points afresh."""
    rng = np.random.default_rng(seed)
    seq = root / "sequence_1"
    seq.mkdir(parents=True)
    sensors = {f"radar_{sid}": {"x": m.x_m, "y": m.y_m, "yaw": m.yaw_rad} for sid, m in DEFAULT_MOUNTINGS.items()}
    (root / "sensors.json").write_text(json.dumps(sensors))
    # Radar cycles: each radar at about 13 Hz, the four staggered.
    frames = []
    for k, sid in enumerate(sorted(DEFAULT_MOUNTINGS)):
        t = np.arange(0.02 + 0.019 * k, duration_s, 0.0755)
        frames += [(float(ti), sid) for ti in t]
    frames.sort()
    rows = []
    world = _world(rng, duration_s, world_points) if world_points else None
    for t, sid in frames:
        m = DEFAULT_MOUNTINGS[sid]
        if world is not None:
            actual_yaw = m.yaw_rad + (mounting_yaw_errors_rad or {}).get(sid, 0.0)
            rows.append(_world_scan(rng, world, t, sid, m, actual_yaw, noise_mps, points_per_scan, moving_share,
                                    azimuth_noise_rad, range_noise_m, detection_probability))
            continue
        az = rng.uniform(-1.0, 1.0, points_per_scan)
        actual_yaw = m.yaw_rad + (mounting_yaw_errors_rad or {}).get(sid, 0.0)  # sensors.json keeps the nominal
        vr = static_radial_velocity(az, m.x_m, m.y_m, actual_yaw, speed(t), yaw_rate(t), lateral_speed(t))
        vr = vr + rng.normal(0.0, noise_mps, points_per_scan)
        moving = rng.random(points_per_scan) < moving_share
        vr[moving] = rng.uniform(-15.0, 15.0, np.count_nonzero(moving))
        rows.append((t, sid, rng.uniform(3.0, 60.0, points_per_scan), az, vr, moving))
    det = np.zeros(sum(r[2].size for r in rows), dtype=list(RADAR_DATA_FIELDS.items()))
    scenes, start = {}, 0
    odo_t = np.arange(0.0, duration_s + 0.5, 0.02)
    for t, sid, rng_m, az, vr, moving in rows:
        n = rng_m.size
        ts = ORIGIN_US + int(round(t * 1e6))
        sl = slice(start, start + n)
        det["timestamp"][sl], det["sensor_id"][sl] = ts, sid
        det["range_sc"][sl], det["azimuth_sc"][sl], det["vr"][sl] = rng_m, az, vr
        det["label_id"][sl] = np.where(moving, 0, STATIC_LABEL)
        odo_index = int(np.argmin(np.abs(odo_t - t)))
        scenes[str(ts)] = {
            "sensor_id": sid, "radar_indices": [start, start + n], "odometry_index": odo_index,
            "odometry_timestamp": ORIGIN_US + int(round(odo_t[odo_index] * 1e6)),
            "prev_timestamp": None, "next_timestamp": None,
        }
        start += n
    odo = np.zeros(odo_t.size, dtype=list(ODOMETRY_FIELDS.items()))
    # The reference's clock runs reference_lag_s behind: its sample stamped t holds the state at t - lag.
    true_t = odo_t - reference_lag_s
    poses = truth_poses(np.maximum(true_t, 0.0))
    x0, y0, yaw0 = initial_pose  # the drive placed in the world: rotated by yaw0, moved to (x0, y0)
    poses = np.column_stack([
        x0 + np.cos(yaw0) * poses[:, 0] - np.sin(yaw0) * poses[:, 1],
        y0 + np.sin(yaw0) * poses[:, 0] + np.cos(yaw0) * poses[:, 1],
        yaw0 + poses[:, 2],
    ])
    odo["timestamp"] = ORIGIN_US + np.round(odo_t * 1e6).astype(np.uint64)
    odo["x_seq"], odo["y_seq"], odo["yaw_seq"] = poses[:, 0], poses[:, 1], poses[:, 2]
    odo["vx"], odo["yaw_rate"] = speed(true_t), yaw_rate(true_t)
    with h5py.File(seq / "radar_data.h5", "w") as f:
        f.create_dataset("radar_data", data=det)
        f.create_dataset("odometry", data=odo)
    doc = {"sequence_name": "synthetic", "first_timestamp": min(int(k) for k in scenes),
           "last_timestamp": max(int(k) for k in scenes), "scenes": scenes}
    (seq / "scenes.json").write_text(json.dumps(doc))
    return seq


def write_bag(path: Path, scans, topic_of_sensor: dict[int, str], ros1: bool = False, drop_field: str | None = None,
              swap_first_two: bool = False, reference_topic: str | None = None) -> Path:
    """Write scans as sensor_msgs/PointCloud2 messages (x, y, z, doppler; float32) to a ROS 2
    bag folder (or a ROS 1 ``.bag`` with ``ros1``); each message stamped with its scan's time.
    ``swap_first_two``: the first two messages keep their places in the bag (receive times)
    but carry each other's scans, so the header stamps go backwards. ``reference_topic``: the
    drive's true motion as nav_msgs/Odometry at 50 Hz (pose from the origin, yaw 0 at start)."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = ts.types
    pc2, pf = types["sensor_msgs/msg/PointCloud2"], types["sensor_msgs/msg/PointField"]
    header, stamp = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    names = [n for n in ("x", "y", "z", "doppler") if n != drop_field]
    msgtype = "sensor_msgs/msg/PointCloud2"
    order = list(scans)
    received = [scan.time_s for scan in order]
    if swap_first_two:
        order[0], order[1] = order[1], order[0]
    writer = Writer1(path) if ros1 else Writer2(path, version=8)
    with writer as w:
        conns = {sid: w.add_connection(topic, msgtype, typestore=ts) for sid, topic in topic_of_sensor.items()}
        for scan, t_received in zip(order, received):
            cols = {"x": scan.range_m * np.cos(scan.azimuth_rad), "y": scan.range_m * np.sin(scan.azimuth_rad),
                    "z": np.zeros(len(scan)), "doppler": scan.radial_velocity_mps}
            table = np.column_stack([cols[n] for n in names]).astype("<f4")
            sec = int(np.floor(scan.time_s))
            msg = pc2(
                header=header(stamp=stamp(sec=sec, nanosec=int(round((scan.time_s - sec) * 1e9))), frame_id="radar"),
                height=1, width=len(scan),
                fields=[pf(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(names)],
                is_bigendian=False, point_step=4 * len(names), row_step=4 * len(names) * len(scan),
                data=np.frombuffer(table.tobytes(), dtype=np.uint8), is_dense=True,
            )
            data = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            w.write(conns[scan.sensor_id], int(round(t_received * 1e9)) + 1, data)
        if reference_topic is not None:
            odo_type = "nav_msgs/msg/Odometry"
            conn = w.add_connection(reference_topic, odo_type, typestore=ts)
            t_ref = np.arange(0.0, max(received) + 0.2, 0.02)
            poses = truth_poses(t_ref)
            for t, (x, y, yaw) in zip(t_ref, poses):
                sec = int(np.floor(t))
                msg = types[odo_type](
                    header=header(stamp=stamp(sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id="odom"),
                    child_frame_id="base_link",
                    pose=types["geometry_msgs/msg/PoseWithCovariance"](
                        pose=types["geometry_msgs/msg/Pose"](
                            position=types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))),
                        ),
                        covariance=np.zeros(36),
                    ),
                    twist=types["geometry_msgs/msg/TwistWithCovariance"](
                        twist=types["geometry_msgs/msg/Twist"](
                            linear=types["geometry_msgs/msg/Vector3"](x=float(speed(t)), y=0.0, z=0.0),
                            angular=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(yaw_rate(t))),
                        ),
                        covariance=np.zeros(36),
                    ),
                )
                data = ts.serialize_ros1(msg, odo_type) if ros1 else ts.serialize_cdr(msg, odo_type)
                w.write(conn, int(round(t * 1e9)) + 1, data)
    return path

"""The RadarScenes loader: a tiny fixture in the data set's layout, and the real sequence when present."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import SHARED_RADARSCENES

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.motion import PiecewiseTwistTrajectory, se3_exp
from radar_odom.scenes.radarscenes import (
    odometry_integration_errors,
    static_doppler_residuals,
    DEFAULT_MOUNTINGS,
    ODOMETRY_FIELDS,
    RADAR_DATA_FIELDS,
    STATIC_LABEL,
    CarTrajectory,
    open_sequence,
    planar_pose_matrices,
    static_radial_velocity,
    summarize_sequence,
)

REAL_SEQUENCE = SHARED_RADARSCENES / "sequence_105"
needs_real_data = pytest.mark.skipif(
    not REAL_SEQUENCE.is_dir(), reason="RadarScenes sequence_105 not present"
)

ORIGIN_US = 5_000_000
TINY_SENSORS = {
    "radar_1": {"x": 3.5, "y": -0.8, "yaw": -1.5},
    "radar_4": {"x": 3.6, "y": 0.9, "yaw": 1.4},
}
# (timestamp [us], sensor_id, number of detections), written to scenes.json out of time order.
TINY_FRAMES = [(ORIGIN_US + 70_000, 1, 4), (ORIGIN_US + 10_000, 1, 3), (ORIGIN_US + 30_000, 4, 2)]


def write_tiny_sequence(
    root: Path,
    *,
    drop_radar_field: str | None = None,
    drop_odometry_field: str | None = None,
    edit_scenes: Callable[[dict], None] | None = None,
    sensors: dict | None = TINY_SENSORS,
) -> Path:
    """A RadarScenes-layout sequence with 6 odometry samples, 3 radar frames and 9 detections.

    Detection i of the file has range 10 + i m, so a test can tell the rows apart. Returns the
    sequence folder ``root/sequence_1``; ``sensors.json`` goes into ``root`` unless None.
    """
    seq = root / "sequence_1"
    seq.mkdir(parents=True)
    n_odo = 6
    odo = np.zeros(n_odo, dtype=[(k, v) for k, v in ODOMETRY_FIELDS.items() if k != drop_odometry_field])
    odo["timestamp"] = ORIGIN_US + 20_000 * np.arange(n_odo)
    if drop_odometry_field != "vx":
        odo["vx"] = 10.0
    if drop_odometry_field != "yaw_rate":
        odo["yaw_rate"] = 0.1
    if drop_odometry_field != "x_seq":
        odo["x_seq"] = 100.0 + 0.2 * np.arange(n_odo)
    ordered = sorted(TINY_FRAMES)
    n_det = sum(n for _, _, n in ordered)
    det = np.zeros(n_det, dtype=[(k, v) for k, v in RADAR_DATA_FIELDS.items() if k != drop_radar_field])
    det["range_sc"] = 10.0 + np.arange(n_det)
    if drop_radar_field != "label_id":
        det["label_id"] = STATIC_LABEL
        det["label_id"][2] = 7  # one pedestrian
    if drop_radar_field != "rcs":
        det["rcs"] = np.linspace(-10, 10, n_det)
    scenes, row = {}, 0
    for k, (ts, sid, n) in enumerate(ordered):
        det["timestamp"][row : row + n] = ts
        det["sensor_id"][row : row + n] = sid
        scenes[str(ts)] = {
            "sensor_id": sid,
            "prev_timestamp": ordered[k - 1][0] if k else None,
            "next_timestamp": ordered[k + 1][0] if k + 1 < len(ordered) else None,
            "odometry_timestamp": int(odo["timestamp"][min(k * 2, n_odo - 1)]),
            "odometry_index": min(k * 2, n_odo - 1),
            "radar_indices": [row, row + n],
        }
        row += n
    with h5py.File(seq / "radar_data.h5", "w") as f:
        f.create_dataset("radar_data", data=det)
        f.create_dataset("odometry", data=odo)
    written = {str(ts): scenes[str(ts)] for ts, _, _ in TINY_FRAMES}  # out of time order
    doc = {
        "sequence_name": "tiny",
        "first_timestamp": ordered[0][0],
        "last_timestamp": ordered[-1][0],
        "scenes": written,
    }
    if edit_scenes is not None:
        edit_scenes(doc)
    (seq / "scenes.json").write_text(json.dumps(doc))
    if sensors is not None:
        (root / "sensors.json").write_text(json.dumps(sensors))
    return seq


def test_tiny_sequence_reads_frames_odometry_and_mountings(tmp_path):
    seq = open_sequence(write_tiny_sequence(tmp_path))
    assert seq.name == "tiny"
    assert seq.n_detections == 9
    assert seq.time_origin_us == ORIGIN_US
    assert seq.duration_s == pytest.approx(0.1)
    assert seq.mountings_path == tmp_path / "sensors.json"
    assert seq.mountings[1].x_m == 3.5 and seq.mountings[4].yaw_rad == 1.4
    # Frames sorted by time, whatever the order in scenes.json.
    np.testing.assert_allclose(seq.frames.times_s, [0.01, 0.03, 0.07])
    np.testing.assert_array_equal(seq.frames.sensor_id, [1, 4, 1])
    np.testing.assert_array_equal(seq.frames.of_sensor(1), [0, 2])
    assert seq.sensor_ids == (1, 4)
    last = seq.frame_detections(2)
    np.testing.assert_array_equal(last.range_m, [15, 16, 17, 18])
    np.testing.assert_array_equal(last.timestamp_us, ORIGIN_US + 70_000)
    np.testing.assert_allclose(seq.detection_times_s(last), 0.07)
    assert seq.frame_detections(0).is_static.tolist() == [True, True, False]
    np.testing.assert_allclose(seq.odometry.vx_mps, 10.0)


def test_reads_only_the_rows_and_fields_asked_for(tmp_path):
    seq = open_sequence(write_tiny_sequence(tmp_path))
    det = seq.read_detections(["range_sc", "label_id"], 2, 5)
    assert len(det) == 3
    np.testing.assert_array_equal(det.range_m, [12, 13, 14])
    assert det.rcs_dbsm is None and det.timestamp_us is None
    assert not det.range_m.flags.writeable
    with pytest.raises(ConfigError, match="fields must be among"):
        seq.read_detections(["uuid"])
    with pytest.raises(ConfigError, match="outside the 9 rows"):
        seq.read_detections(None, 0, 10)
    with pytest.raises(ConfigError, match="'timestamp', which was not read"):
        seq.detection_times_s(det)
    np.testing.assert_array_equal(det.subset(det.range_m > 12).range_m, [13, 14])


def test_published_mountings_when_sensors_json_is_absent(tmp_path):
    seq = open_sequence(write_tiny_sequence(tmp_path, sensors=None))
    assert seq.mountings_path is None
    assert seq.mountings[1] == DEFAULT_MOUNTINGS[1]
    x, y, yaw = seq.mounting_arrays([1, 4, 1])
    np.testing.assert_allclose(x, [3.663, 3.663, 3.663])
    np.testing.assert_allclose(yaw, [-1.48418552, 1.484, -1.48418552])
    assert "published defaults" in "\n".join(summarize_sequence(seq).lines())


@pytest.mark.parametrize("name", ["radar_data.h5", "scenes.json"])
def test_missing_file_is_named(tmp_path, name):
    seq = write_tiny_sequence(tmp_path)
    (seq / name).unlink()
    with pytest.raises(DataFormatError, match=rf"{name}: no such file"):
        open_sequence(seq)


def test_missing_folder_is_named(tmp_path):
    with pytest.raises(DataFormatError, match="no such sequence folder"):
        open_sequence(tmp_path / "nothing")


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"drop_radar_field": "rcs"}, r"radar_data\.h5: dataset 'radar_data' has no field 'rcs'"),
        ({"drop_radar_field": "label_id"}, r"radar_data\.h5: dataset 'radar_data' has no field 'label_id'"),
        ({"drop_odometry_field": "yaw_rate"}, r"radar_data\.h5: dataset 'odometry' has no field 'yaw_rate'"),
    ],
)
def test_missing_field_is_named_with_its_file(tmp_path, kwargs, pattern):
    with pytest.raises(DataFormatError, match=pattern):
        open_sequence(write_tiny_sequence(tmp_path, **kwargs))


def test_optional_string_fields_may_be_absent(tmp_path):
    seq = open_sequence(write_tiny_sequence(tmp_path, drop_radar_field="uuid"))
    assert seq.n_detections == 9


def _edit_first(field: str, value: object) -> Callable[[dict], None]:
    def edit(doc: dict) -> None:
        entry = doc["scenes"][str(ORIGIN_US + 10_000)]
        if value is None:
            del entry[field]
        else:
            entry[field] = value

    return edit


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (
            _edit_first("radar_indices", [0, 99]),
            r"scenes\.json: field 'scenes\[\"5010000\"\]\.radar_indices' = \[0, 99\] lies outside the 9 rows",
        ),
        (_edit_first("radar_indices", [4, 2]), r"radar_indices' = \[4, 2\] lies outside"),
        (
            _edit_first("odometry_index", 6),
            r"scenes\.json: field 'scenes\[\"5010000\"\]\.odometry_index' = 6 lies outside the 6 samples",
        ),
        (
            _edit_first("sensor_id", None),
            r"scenes\.json: field 'scenes\[\"5010000\"\]\.sensor_id' is missing",
        ),
        (_edit_first("radar_indices", None), r"radar_indices' must be \[start, end\]"),
        (lambda doc: doc.pop("scenes"), r"scenes\.json: field 'scenes' is missing"),
    ],
)
def test_bad_scenes_json_is_named(tmp_path, edit, pattern):
    with pytest.raises(DataFormatError, match=pattern):
        open_sequence(write_tiny_sequence(tmp_path, edit_scenes=edit))


def test_bad_sensors_json_is_named(tmp_path):
    with pytest.raises(DataFormatError, match=r"sensors\.json: field 'radar_1\.yaw' is missing"):
        open_sequence(write_tiny_sequence(tmp_path, sensors={"radar_1": {"x": 1.0, "y": 0.0}}))
    with pytest.raises(DataFormatError, match=r"sensors\.json: no mounting for sensor\(s\) \[4\]"):
        open_sequence(
            write_tiny_sequence(tmp_path / "b", sensors={"radar_1": {"x": 1.0, "y": 0.0, "yaw": 0.0}})
        )


def _odometry_of(vx: np.ndarray, w: np.ndarray, dt: float = 0.02):
    from radar_odom.scenes.radarscenes import Odometry

    n = vx.size
    t = np.arange(n) * dt
    return Odometry(
        (ORIGIN_US + np.round(t * 1e6)).astype(np.uint64),
        t,
        np.full(n, 1.0),
        np.full(n, -2.0),
        np.full(n, 0.5),
        vx.astype(float),
        w.astype(float),
    )


def test_constant_twist_drives_a_circle():
    v, w = 8.0, 0.4
    car = CarTrajectory.from_odometry(_odometry_of(np.full(50, v), np.full(50, w)))
    t = np.linspace(0, 0.98, 37)
    x, y, yaw = car.planar(t)
    # Centre of the circle: radius v / w to the left of the start pose.
    cx, cy = 1.0 - v / w * np.sin(0.5), -2.0 + v / w * np.cos(0.5)
    np.testing.assert_allclose(np.hypot(x - cx, y - cy), v / w, atol=1e-9)
    np.testing.assert_allclose(yaw, 0.5 + w * t, atol=1e-12)
    np.testing.assert_allclose(car.twists(t)[:, [0, 1, 5]], [[v, 0, w]] * t.size)


def test_odometry_mode_is_a_piecewise_twist_trajectory():
    rng = np.random.default_rng(3)
    car = CarTrajectory.from_odometry(_odometry_of(rng.uniform(5, 15, 40), rng.uniform(-0.5, 0.5, 40)))
    mount = se3_exp([2.0, -0.9, 0.5, 0.0, 0.0, -np.pi / 2])
    t = np.linspace(-0.05, 0.85, 61)  # includes extrapolation at both ends
    pwt = car.to_piecewise_twist()
    assert isinstance(pwt, PiecewiseTwistTrajectory)
    np.testing.assert_allclose(pwt.poses(t), car.poses(t), atol=1e-9)
    np.testing.assert_allclose(car.to_piecewise_twist(mount).poses(t), car.poses(t) @ mount, atol=1e-9)


def test_poses_mode_passes_through_the_recorded_poses():
    from radar_odom.scenes.radarscenes import Odometry

    rng = np.random.default_rng(4)
    n = 30
    t = np.cumsum(rng.uniform(0.01, 0.05, n))
    t -= t[0]
    odo = Odometry(
        (ORIGIN_US + np.round(t * 1e6)).astype(np.uint64),
        t,
        np.cumsum(rng.uniform(0.1, 0.4, n)),
        np.cumsum(rng.normal(0, 0.05, n)),
        np.cumsum(rng.normal(0, 0.01, n)),
        np.full(n, 10.0),
        np.zeros(n),
    )
    car = CarTrajectory.from_odometry(odo, "poses")
    x, y, yaw = car.planar(t)
    np.testing.assert_allclose(np.stack([x, y, yaw]), np.stack([odo.x_m, odo.y_m, odo.yaw_rad]), atol=1e-9)
    np.testing.assert_allclose(car.poses(t), planar_pose_matrices(odo.x_m, odo.y_m, odo.yaw_rad), atol=1e-9)
    with pytest.raises(ConfigError, match="mode must be"):
        CarTrajectory.from_odometry(odo, "spline")  # type: ignore[arg-type]


def test_static_doppler_model_signs():
    # A radar looking forward (yaw 0) on the car's nose sees a point ahead approach at -vx.
    assert static_radial_velocity(0.0, 3.0, 0.0, 0.0, 10.0, 0.0) == pytest.approx(-10.0)
    # A right-looking sensor at (3, -0.8) on a car turning left at 0.5 rad/s moves with
    # (-w y_m, w x_m) = (0.4, 1.5) m/s: away from a point on its boresight (the car's -y) ...
    assert static_radial_velocity(0.0, 3.0, -0.8, -np.pi / 2, 0.0, 0.5) == pytest.approx(1.5)
    # ... and towards a point at azimuth +90 deg (the car's forward direction).
    assert static_radial_velocity(np.pi / 2, 3.0, -0.8, -np.pi / 2, 0.0, 0.5) == pytest.approx(-0.4)


def test_summary_counts(tmp_path):
    summary = summarize_sequence(open_sequence(write_tiny_sequence(tmp_path)))
    assert summary.n_frames == 3 and summary.frames_per_sensor == {1: 2, 4: 1}
    assert summary.static_share == pytest.approx(8 / 9)
    assert summary.speed_mps == (10.0, 10.0, 10.0)
    assert summary.distance_m == pytest.approx(1.0)
    # 0.1 s of odometry: frames start every 18.5 ms and need 5.12 ms of chirps.
    assert summary.n_virtual_frames == 6
    assert any(line.startswith("virtual frames") for line in summary.lines())


# --- the real sequence ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_sequence():
    return open_sequence(REAL_SEQUENCE)


@needs_real_data
def test_real_sequence_layout(real_sequence):
    assert real_sequence.name == "sequence_105"
    assert real_sequence.mountings_path.resolve() == (SHARED_RADARSCENES / "sensors.json").resolve()
    assert real_sequence.sensor_ids == (1, 2, 3, 4)
    assert real_sequence.n_detections > 1_000_000
    assert np.all(real_sequence.frames.stop[:-1] == real_sequence.frames.start[1:])


@needs_real_data
def test_real_odometry_integration_reproduces_the_recorded_positions(real_sequence):
    """Integrating vx and yaw rate over 10 s lands within 1 % of the distance of x_seq, y_seq."""
    errors = odometry_integration_errors(real_sequence, window_s=10.0, step_s=1.0)
    assert errors[0] < 0.01  # the first 10 s
    assert np.mean(errors < 0.01) >= 0.95  # nearly every window; the worst lies in the sharpest curve
    assert errors.max() < 0.015
    assert np.median(errors) < 0.003


@needs_real_data
def test_real_static_detections_follow_the_doppler_model(real_sequence):
    """vr of static detections = -(sensor velocity . line of sight), through the loader's mountings."""
    residual = static_doppler_residuals(real_sequence)
    assert np.median(np.abs(residual)) < 0.1
    # With the azimuth's sign flipped the model is far off: the sign convention is tested.
    assert np.median(np.abs(static_doppler_residuals(real_sequence, flip_azimuth=True))) > 1.0

"""Built-in scenes: generated in the RadarScenes layout, read back through the loader."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.scenes import BUILTIN_SCENES, load_sequence, resolve_sequence_path
from radar_odom.scenes.radarscenes import (
    ODOMETRY_FIELDS,
    RADAR_DATA_FIELDS,
    STATIC_LABEL,
    open_sequence,
    static_radial_velocity,
)
from radar_odom.scenes.synthetic import GENERATOR_VERSION, builtin_scene_path, default_cache_dir

SCENE_KEYS = {
    "sensor_id",
    "prev_timestamp",
    "next_timestamp",
    "prev_timestamp_same_sensor",
    "next_timestamp_same_sensor",
    "odometry_timestamp",
    "odometry_index",
    "image_name",
    "radar_indices",
}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module", params=sorted(BUILTIN_SCENES))
def scene_path(request, cache):
    return builtin_scene_path(request.param, cache)


def test_files_have_the_data_set_layout_and_dtypes(scene_path):
    assert scene_path.parent.name == f"scenes-v{GENERATOR_VERSION}"
    assert (scene_path.parent / "sensors.json").is_file()  # in the sequence's parent, as the data set
    with h5py.File(scene_path / "radar_data.h5", "r") as f:
        assert sorted(f.keys()) == ["odometry", "radar_data"]
        assert f["radar_data"].dtype == np.dtype(list(RADAR_DATA_FIELDS.items()))
        assert f["odometry"].dtype == np.dtype(list(ODOMETRY_FIELDS.items()))
        odo_ts = f["odometry"]["timestamp"]
        radar_ts = f["radar_data"]["timestamp"]
    rate = 1e6 / np.median(np.diff(odo_ts.astype(np.int64)))  # timestamps in microseconds
    assert 20 <= rate <= 50
    doc = json.loads((scene_path / "scenes.json").read_text())
    assert doc["sequence_name"] == scene_path.name
    entries = list(doc["scenes"].items())
    assert all(set(entry) == SCENE_KEYS for _, entry in entries)
    starts = np.array([e["radar_indices"] for _, e in entries])
    assert starts[0, 0] == 0 and np.all(starts[1:, 0] == starts[:-1, 1]) and starts[-1, 1] == radar_ts.size
    for key, entry in entries[:50]:
        assert np.all(radar_ts[slice(*entry["radar_indices"])] == int(key))
        assert entry["odometry_timestamp"] == odo_ts[entry["odometry_index"]]
    # prev/next links, same sensor or any sensor
    key, entry = entries[10]
    assert doc["scenes"][str(entry["next_timestamp"])]["prev_timestamp"] == int(key)
    same = doc["scenes"][str(entry["next_timestamp_same_sensor"])]
    assert same["sensor_id"] == entry["sensor_id"] and same["prev_timestamp_same_sensor"] == int(key)


def test_drive_has_straights_and_turns_at_city_speeds(scene_path):
    seq = open_sequence(scene_path)
    odo = seq.odometry
    assert 20.0 <= seq.duration_s <= 30.0
    assert seq.duration_s - 0.00512 >= 300 * 18.5e-3 + 10.0  # 300 virtual frames with margin
    assert 5.0 <= odo.vx_mps.min() and odo.vx_mps.max() <= 15.0
    assert np.mean(np.abs(odo.yaw_rate_radps) < 1e-6) > 0.3  # straight parts
    assert np.max(np.abs(odo.yaw_rate_radps)) > 0.15  # and turns
    assert abs(odo.yaw_rad[-1] - odo.yaw_rad[0]) > np.deg2rad(20)
    assert seq.sensor_ids == (1, 2, 3, 4)
    per_sensor_hz = len(seq.frames.of_sensor(1)) / seq.duration_s
    assert 10 <= per_sensor_hz <= 20


def test_scene_contents(cache):
    labels = {}
    for name in BUILTIN_SCENES:
        seq = load_sequence(name, cache)
        det = seq.read_detections(["label_id"])
        labels[name] = set(np.unique(det.label_id).tolist())
        assert 0.9 < np.mean(det.is_static) < 0.995
    assert {STATIC_LABEL, 0, 7} <= labels["scene1"]  # cars and pedestrians move in the city street
    assert {STATIC_LABEL, 5} <= labels["scene2"]  # cyclists on the campus road


def test_loader_reproduces_the_generators_ground_truth(scene_path):
    seq = open_sequence(scene_path)
    odo = seq.odometry
    x, y, yaw = seq.car_trajectory("odometry").planar(odo.times_s)
    np.testing.assert_allclose(x, odo.x_m, atol=1e-4)  # float32 storage of ~100 m
    np.testing.assert_allclose(y, odo.y_m, atol=1e-4)
    np.testing.assert_allclose(yaw, odo.yaw_rad, atol=1e-6)


def test_detections_follow_the_data_sets_conventions(scene_path):
    seq = open_sequence(scene_path)
    det = seq.read_detections()
    mx, my, myaw = seq.mounting_arrays(det.sensor_id)
    # x_cc, y_cc from range and azimuth through the mounting
    np.testing.assert_allclose(det.x_cc_m, mx + det.range_m * np.cos(det.azimuth_rad + myaw), atol=1e-4)
    np.testing.assert_allclose(det.y_cc_m, my + det.range_m * np.sin(det.azimuth_rad + myaw), atol=1e-4)
    # static detections obey the Doppler model of the loader's twist and mountings
    twist = seq.car_trajectory().twists(seq.detection_times_s(det))
    predicted = static_radial_velocity(det.azimuth_rad, mx, my, myaw, twist[:, 0], twist[:, 5])
    residual = (det.vr_mps - predicted)[det.is_static]
    assert np.median(np.abs(residual)) < 0.1
    assert np.median(np.abs(det.vr_compensated_mps[det.is_static])) < 0.1
    # moving objects move: their compensated radial velocity is not zero
    assert np.median(np.abs(det.vr_compensated_mps[~det.is_static])) > 0.3
    assert np.all(np.abs(det.azimuth_rad) <= np.deg2rad(71.5))  # +-70 deg plus the azimuth noise
    assert np.all((det.range_m > 0) & (det.range_m < 101))


def test_generation_is_deterministic(tmp_path, cache):
    first = builtin_scene_path("scene1", cache)
    again = builtin_scene_path("scene1", tmp_path)
    assert (first / "scenes.json").read_text() == (again / "scenes.json").read_text()
    with h5py.File(first / "radar_data.h5", "r") as a, h5py.File(again / "radar_data.h5", "r") as b:
        for name in ("radar_data", "odometry"):
            assert np.array_equal(a[name][()], b[name][()])


def test_cache_is_reused(cache):
    path = builtin_scene_path("scene2", cache)
    stamp = (path / "radar_data.h5").stat().st_mtime_ns
    assert builtin_scene_path("scene2", cache) == path
    assert (path / "radar_data.h5").stat().st_mtime_ns == stamp
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_names_and_paths(cache, monkeypatch, tmp_path):
    with pytest.raises(ConfigError, match="unknown built-in scene 'scene9'"):
        builtin_scene_path("scene9", cache)
    with pytest.raises(DataFormatError, match="not a built-in scene"):
        resolve_sequence_path(tmp_path / "missing")
    monkeypatch.setenv("RADAR_ODOM_CACHE", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"
    monkeypatch.delenv("RADAR_ODOM_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "radar_odom"
    # An existing folder is read as it is.
    existing = builtin_scene_path("scene1", cache)
    assert resolve_sequence_path(existing) == existing

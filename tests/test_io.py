import h5py
import numpy as np
import pytest

from radar_odom import ArrayGeometry, DataFormatError, RadarConfig, SimulationConfig, draw_case_a, simulate_frame
from radar_odom.io import load_frame, save_frame


@pytest.fixture
def frame(small_radar, rng):
    draw = draw_case_a(rng, 5)
    return simulate_frame(draw.scatterers, draw.motion, small_radar, ArrayGeometry.ura(4, 4, radar=small_radar), rng=1)


def test_round_trip_is_exact(tmp_path, frame):
    path = save_frame(tmp_path / "f.h5", frame)
    back = load_frame(path)
    np.testing.assert_array_equal(back.cube, frame.cube)
    assert back.cube.dtype == np.complex64
    assert back.radar == frame.radar
    np.testing.assert_array_equal(back.array.element_positions_m, frame.array.element_positions_m)
    np.testing.assert_array_equal(back.truth.velocity_mps, frame.truth.velocity_mps)
    np.testing.assert_array_equal(back.truth.angular_velocity_radps, frame.truth.angular_velocity_radps)
    assert back.start_time_s == frame.start_time_s


def test_tdm_offsets_and_conjugate_convention_round_trip(tmp_path):
    radar = RadarConfig(n_samples=32, n_chirps=4, frame_period_s=1e-3, beat_sign=1)
    array = ArrayGeometry.mimo([[0, 0, 0], [0, 0.008, 0]], [[0, 0, 0], [0, 0.002, 0]], tdm_slot_s=5e-6, radar=radar)
    draw = draw_case_a(np.random.default_rng(0), 2)
    frame = simulate_frame(draw.scatterers, draw.motion, radar, array, config=SimulationConfig(snr_db=None))
    back = load_frame(save_frame(tmp_path / "tdm.h5", frame))
    assert back.radar.beat_sign == 1
    np.testing.assert_array_equal(back.array.channel_time_offsets_s, array.channel_time_offsets_s)


def test_file_layout_is_format_v1(tmp_path, frame):
    path = save_frame(tmp_path / "f.h5", frame)
    with h5py.File(path, "r") as f:
        assert f["cube"].dtype == np.complex64
        assert f["cube"].shape == (16, 64, 128)
        assert set(f["radar"].attrs) >= {"carrier_hz", "slope_hz_per_s", "sample_rate_hz", "pri_s", "beat_sign"}
        assert f["radar/element_positions_m"].shape == (16, 3)
        assert f["truth/velocity_mps"].shape == (3,)
        assert f["truth/angular_velocity_radps"].shape == (3,)
        assert f.attrs["format_version"] == 1


def _broken(tmp_path, frame, edit):
    path = save_frame(tmp_path / "bad.h5", frame)
    with h5py.File(path, "a") as f:
        edit(f)
    return path


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda f: f.__delitem__("cube"), "cube"),
        (lambda f: f["radar"].attrs.__delitem__("pri_s"), "radar/pri_s"),
        (lambda f: f["radar"].attrs.__setitem__("beat_sign", 3), "beat_sign"),
        (lambda f: f["radar"].__delitem__("element_positions_m"), "radar/element_positions_m"),
        (
            lambda f: (f["radar"].__delitem__("element_positions_m"), f["radar"].create_dataset("element_positions_m", data=np.zeros((15, 3)))),
            "radar/element_positions_m",
        ),
        (lambda f: (f.__delitem__("cube"), f.create_dataset("cube", data=np.zeros((16, 64, 128)))), "cube"),
        (lambda f: f["truth"].__delitem__("velocity_mps"), "truth/velocity_mps"),
        (lambda f: f["radar"].create_dataset("channel_time_offsets_s", data=np.zeros(3)), "channel_time_offsets_s"),
    ],
)
def test_bad_files_name_the_file_and_field(tmp_path, frame, edit, field):
    path = _broken(tmp_path, frame, edit)
    with pytest.raises(DataFormatError, match=field) as info:
        load_frame(path)
    assert "bad.h5" in str(info.value)


def test_missing_and_non_hdf5_files(tmp_path):
    with pytest.raises(DataFormatError, match="no such frame file"):
        load_frame(tmp_path / "nope.h5")
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    with pytest.raises(DataFormatError, match="not an HDF5 file"):
        load_frame(junk)


def test_writing_into_a_missing_folder_is_a_clear_error(tmp_path, frame):
    with pytest.raises(DataFormatError, match="does not exist"):
        save_frame(tmp_path / "no" / "f.h5", frame)

"""``radar-odom scene info`` and ``radar-odom scene plot``."""

from __future__ import annotations

import pytest
from conftest import SHARED_RADARSCENES
from test_scenes_radarscenes import write_tiny_sequence

from radar_odom.cli import main

REAL_SEQUENCE = SHARED_RADARSCENES / "sequence_105"


@pytest.fixture
def cache(tmp_path_factory, monkeypatch):
    folder = tmp_path_factory.getbasetemp() / "scene-cli-cache"
    monkeypatch.setenv("RADAR_ODOM_CACHE", str(folder))
    return folder


def test_scene_help_lists_info_and_plot(capsys):
    with pytest.raises(SystemExit) as info:
        main(["scene", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "info" in out and "plot" in out


def test_info_of_a_built_in_scene(cache, capsys):
    assert main(["scene", "info", "scene1"]) == 0
    out = capsys.readouterr().out
    assert "sequence        scene1" in out
    assert str(cache) in out  # generated into the cache folder
    for label in (
        "duration",
        "radar frames",
        "per sensor 1:",
        "detections",
        "% static",
        "speed",
        "yaw rate",
        "distance",
        "virtual frames",
        "of 18.5 ms",
        "built-in",
    ):
        assert label in out


def test_info_of_a_sequence_folder(tmp_path, capsys):
    folder = write_tiny_sequence(tmp_path)
    assert main(["scene", "info", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "sequence        tiny" in out
    assert "radar frames    3 (per sensor 1: 2, 4: 1)" in out
    assert "detections      9 (88.9 % static)" in out
    assert "built-in" not in out


@pytest.mark.skipif(not REAL_SEQUENCE.is_dir(), reason="RadarScenes sequence_105 not present")
def test_info_of_the_real_sequence(capsys):
    assert main(["scene", "info", str(REAL_SEQUENCE)]) == 0
    out = capsys.readouterr().out
    assert "sequence        sequence_105" in out
    assert "radar frames    6478" in out
    assert "detections      1071716" in out


def test_plot_writes_a_png(cache, tmp_path, capsys):
    out = tmp_path / "scene2.png"
    assert main(["scene", "plot", "scene2", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in capsys.readouterr().out


def test_known_errors_are_one_line(tmp_path, capsys):
    assert main(["scene", "info", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "not a built-in scene" in err and "Traceback" not in err and err.count("\n") == 1
    folder = write_tiny_sequence(tmp_path / "bad")
    (folder / "scenes.json").write_text("{")
    assert main(["scene", "info", str(folder)]) == 2
    assert "scenes.json: not a readable JSON file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["scene", "plot", "scene1", "--out", str(tmp_path / "x.jpg")])
    assert info.value.code == 2

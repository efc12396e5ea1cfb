"""write_outputs and ``radar-odom evaluate --out``: one run's files, whole, or nothing new."""

from __future__ import annotations

import errno
import json
import os
from dataclasses import replace
from pathlib import Path

import pytest

import radar_odom.report as report
from radar_odom.cli import main
from radar_odom.errors import ConfigError, OutputError
from radar_odom.evaluate import EvaluationConfig, evaluate
from radar_odom.executor import LocalExecutor
from radar_odom.report import write_outputs
from radar_odom.scenes.drive import DriveConfig

TWO_METHODS = EvaluationConfig(
    scenes=("scene1",),
    frames=3,
    start_frame=100,
    methods=("kellner", "kellner-2d"),
    fusion=("dead-reckoning",),
    chunk_frames=3,
    drive=DriveConfig(max_scatterers=40),
)


@pytest.fixture(scope="module")
def two():
    """A run of two methods."""
    return evaluate(TWO_METHODS, LocalExecutor(1))


@pytest.fixture(scope="module")
def one(two):
    """The same run with one method only: another run's set of files."""
    config = replace(two.config, methods=("kellner",))
    return replace(two, config=config, methods=tuple(m for m in two.methods if m.method == "kellner"))


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by relative path, with its content."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def siblings(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir())


def test_a_non_empty_folder_is_refused_and_left_alone(two, one, tmp_path):
    out = tmp_path / "R"
    write_outputs(two, out, figures=False)
    before = snapshot(out)
    with pytest.raises(ConfigError, match=f"{out}.*not empty.*overwrite"):
        write_outputs(one, out, figures=False)
    assert snapshot(out) == before and siblings(tmp_path) == ["R"]


def test_an_empty_folder_is_filled(one, tmp_path):
    out = tmp_path / "R"
    out.mkdir()
    paths = write_outputs(one, out, figures=False)
    assert (out / "results.json").is_file() and all(p.is_file() and out in p.parents for p in paths)
    assert siblings(tmp_path) == ["R"]


def test_overwrite_replaces_the_whole_set(two, one, tmp_path):
    out = tmp_path / "R"
    write_outputs(two, out, figures=False)
    assert (out / "estimates" / "scene1__kellner-2d.json").is_file()
    paths = write_outputs(one, out, figures=False, overwrite=True)
    fresh = tmp_path / "fresh"
    write_outputs(one, fresh, figures=False)
    after, expected = snapshot(out), snapshot(fresh)
    assert sorted(after) == sorted(expected)  # no file of the first run is left
    assert not any("kellner-2d" in name for name in after)
    assert after["results.json"] == expected["results.json"]
    assert sorted(p.relative_to(out).as_posix() for p in paths) == sorted(after)
    assert siblings(tmp_path) == ["R", "fresh"]  # neither staging nor the old folder remain


@pytest.mark.parametrize("exists", [True, False])
def test_a_failed_write_keeps_the_previous_folder_and_leaves_no_staging(two, one, tmp_path, monkeypatch, exists):
    out = tmp_path / "R"
    if exists:
        write_outputs(two, out, figures=False)
    before = snapshot(out) if exists else None
    calls = []

    def disk_full(trajectory, path):
        calls.append(path)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(report, "write_covariances", disk_full)
    with pytest.raises(OutputError, match=f"{out}.*No space left"):
        write_outputs(one, out, figures=False, overwrite=True)
    assert calls  # it failed half-way, after results.json and the first TUM files
    assert siblings(tmp_path) == (["R"] if exists else [])
    if exists:
        assert snapshot(out) == before


def test_an_interrupt_keeps_the_previous_folder_and_leaves_no_staging(two, one, tmp_path, monkeypatch):
    out = tmp_path / "R"
    write_outputs(two, out, figures=False)
    before = snapshot(out)

    def interrupted(result, scene, out_dir):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "plot_scene", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(one, out, figures=True, overwrite=True)
    assert snapshot(out) == before and siblings(tmp_path) == ["R"]


@pytest.mark.parametrize("exists", [True, False])
def test_while_writing_the_target_is_untouched_and_the_staging_folder_says_so(two, one, tmp_path, monkeypatch, exists):
    out = tmp_path / "R"
    if exists:
        write_outputs(two, out, figures=False)
    before = snapshot(out) if exists else None
    seen = {}

    def figures(result, scene, out_dir):
        staging = [p for p in tmp_path.iterdir() if p.name != "R"]
        seen["staging"] = [p.name for p in staging]
        seen["target"] = snapshot(out) if out.exists() else None
        seen["inside"] = Path(out_dir) in staging and (Path(out_dir) / "results.json").is_file()
        path = Path(out_dir) / f"{scene}_trajectories.png"
        path.write_bytes(b"png")
        return [path]

    monkeypatch.setattr(report, "plot_scene", figures)
    paths = write_outputs(one, out, figures=True, overwrite=True)
    (name,) = seen["staging"]
    assert name.startswith(".R.") and "staging" in name and seen["inside"]
    assert seen["target"] == before
    assert out / "scene1_trajectories.png" in paths and (out / "scene1_trajectories.png").is_file()
    assert "(scene1_trajectories.png)" in (out / "report.md").read_text()
    assert siblings(tmp_path) == ["R"]


def test_a_failed_swap_puts_the_previous_folder_back(two, one, tmp_path, monkeypatch):
    out = tmp_path / "R"
    write_outputs(two, out, figures=False)
    before = snapshot(out)
    rename = os.rename

    def failing(src, dst, *args, **kwargs):
        if ".staging-" in Path(src).name:
            raise OSError(errno.EXDEV, os.strerror(errno.EXDEV))
        return rename(src, dst, *args, **kwargs)

    monkeypatch.setattr(report.os, "rename", failing)
    with pytest.raises(OutputError, match=f"{out}.*into place"):
        write_outputs(one, out, figures=False, overwrite=True)
    monkeypatch.undo()
    assert snapshot(out) == before and siblings(tmp_path) == ["R"]


def test_a_file_or_a_missing_parent_is_refused(one, tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        write_outputs(one, tmp_path / "file", figures=False, overwrite=True)
    with pytest.raises(ConfigError, match="parent"):
        write_outputs(one, tmp_path / "no" / "R", figures=False)


def _cli(out: Path, *extra: str) -> list[str]:
    argv = ["evaluate", "--scene", "scene1", "--frames", "3", "--fusion", "dead-reckoning", "--workers", "1"]
    return argv + ["--quiet", "--no-figures", "--out", str(out), *extra]


def test_cli_refuses_a_non_empty_out_before_running(tmp_path, capsys, monkeypatch):
    out = tmp_path / "R"
    out.mkdir()
    (out / "results.json").write_text("[]\n")
    import radar_odom.evaluate

    def never(*args, **kwargs):
        pytest.fail("the evaluation ran although --out was refused")

    monkeypatch.setattr(radar_odom.evaluate, "evaluate", never)
    assert main(_cli(out, "--methods", "kellner")) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("radar-odom evaluate: error: --out") and "--overwrite" in err
    assert (out / "results.json").read_text() == "[]\n"


def test_cli_second_run_with_overwrite_replaces_the_first_whole(tmp_path, capsys):
    out = tmp_path / "R"
    assert main(_cli(out, "--start-frame", "50", "--methods", "kellner,kellner-2d")) == 0
    assert (out / "estimates" / "scene1__kellner-2d.json").is_file()
    assert main(_cli(out, "--start-frame", "100", "--methods", "kellner", "--overwrite")) == 0
    rows = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in rows] == ["kellner"]
    names = snapshot(out)
    assert not any("kellner-2d" in name for name in names)
    settings = json.loads((out / "settings.json").read_text())
    assert settings["command_equivalent"]["start_frame"] == 100
    assert siblings(tmp_path) == ["R"]


def test_overwrite_replaces_only_an_earlier_run(one, tmp_path):
    target = tmp_path / "data"
    (target / "sub").mkdir(parents=True)
    (target / "sub" / "important.txt").write_text("precious")
    with pytest.raises(ConfigError, match="no earlier run"):
        write_outputs(one, target, figures=False, overwrite=True)
    assert (target / "sub" / "important.txt").read_text() == "precious"
    assert main(_cli(target, "--methods", "kellner", "--overwrite")) == 2  # refused before running
    assert (target / "sub" / "important.txt").read_text() == "precious"

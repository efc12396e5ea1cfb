"""The `estimate` and `montecarlo` subcommands."""

import json

import pytest

from radar_odom.cli import _MONTE_CARLO_CASES, main
from radar_odom.frame import Frame
from radar_odom.io import load_frame, save_frame
from radar_odom.montecarlo import CASES

KEYS = {"velocity_mps", "angular_velocity_radps", "covariance", "valid", "n_detections"}


@pytest.fixture(scope="module")
def frame_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "f.h5"
    assert main(["simulate", "--targets", "50", "--seed", "1", "--out", str(path), "--quiet"]) == 0
    return path


def test_estimate_json_is_one_object_with_the_error(frame_file, capsys):
    capsys.readouterr()
    assert main(["estimate", str(frame_file), "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    data = json.loads(out)
    assert KEYS | {"error"} <= set(data)
    assert data["valid"] is True and data["n_detections"] >= 6
    assert len(data["covariance"]) == 6 and all(len(row) == 6 for row in data["covariance"])
    truth = load_frame(frame_file).truth
    velocity_error = data["error"]["velocity_mps"]
    for estimate, true, error in zip(data["velocity_mps"], truth.velocity_mps, velocity_error):
        assert error == pytest.approx(estimate - true, abs=1e-12)
        assert abs(error) < 0.05
    assert len(data["error"]["angular_velocity_radps"]) == 3


def test_estimate_json_without_truth_has_no_error(frame_file, tmp_path, capsys):
    frame = load_frame(frame_file)
    bare = save_frame(tmp_path / "bare.h5", Frame(frame.cube, frame.radar, frame.array, frame.start_time_s, None))
    capsys.readouterr()
    assert main(["estimate", str(bare), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert KEYS <= set(data) and "error" not in data


def test_estimate_prints_readable_lines(frame_file, capsys):
    capsys.readouterr()
    assert main(["estimate", str(frame_file)]) == 0
    out = capsys.readouterr().out
    assert "method yuan, valid" in out
    assert "velocity [m/s]: vx = " in out and "angular velocity [rad/s]: wx = " in out
    assert "velocity error [m/s] (estimate - file truth)" in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


def test_estimate_missing_file_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["estimate", str(tmp_path / "missing.h5"), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1
    assert "missing.h5: no such frame file" in captured.err and "Traceback" not in captured.err


def test_estimate_unknown_method_is_exit_2(frame_file, capsys):
    assert main(["estimate", str(frame_file), "--method", "no-such-method"]) == 2
    assert "unknown estimator 'no-such-method'" in capsys.readouterr().err


def test_montecarlo_writes_results_and_table(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["montecarlo", "A", "--trials", "2", "--out", str(out), "--workers", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    data = json.loads((out / "results.json").read_text())
    assert (data["case"], data["trials"], data["seed"]) == ("A", 2, 0)
    assert set(data["methods"]["yuan"]) >= {"vx", "vy", "vz", "wx", "wy", "wz", "n_valid"}
    table = (out / "table.md").read_text()
    assert "yuan: mean abs error; variance" in table
    assert table.splitlines()[0] in printed  # the table is printed
    assert f"wrote {out / 'results.json'}" in printed and f"wrote {out / 'table.md'}" in printed


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["montecarlo", "F", "--out", "{tmp}/x"], "expected one of A, B, C, D, E, got F"),
        (["montecarlo", "A", "--out", "{tmp}/missing/x"], "does not exist"),
        (["montecarlo", "A", "--trials", "0", "--out", "{tmp}/x"], "expected a positive integer, got 0"),
    ],
)
def test_montecarlo_bad_arguments_exit_2(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as info:
        main([a.format(tmp=tmp_path) for a in argv])
    assert info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_montecarlo_unknown_method_fails_fast(tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["montecarlo", "A", "--trials", "1", "--out", str(out), "--methods", "yuan,nope", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown estimator 'nope'" in err
    assert not out.exists()


def test_cli_case_names_match_the_registry():
    assert _MONTE_CARLO_CASES == tuple(CASES)

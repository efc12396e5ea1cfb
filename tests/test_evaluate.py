"""The sequence evaluation: rows, physics of the numbers, reproducibility, executors, outputs, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from radar_odom.cli import main
from radar_odom.errors import ConfigError
from radar_odom.evaluate import RESULT_KEYS, EvaluationConfig, evaluate, rows_equal
from radar_odom.executor import DaskExecutor, LocalExecutor, make_executor
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.report import format_rows, format_tables, write_outputs
from radar_odom.scenes.drive import DriveConfig

# A short, cheap evaluation: 6 frames of scene1 with at most 80 scatterers per frame, cut
# into chunks of 3 frames so that the chunk boundary (and NDT's warm-up frame) is exercised.
SHORT = EvaluationConfig(
    scenes=("scene1",),
    frames=6,
    start_frame=100,
    methods=("yuan", "kellner", "ndt"),
    fusion=("dead-reckoning", "gtsam-batch"),
    chunk_frames=3,
    drive=DriveConfig(max_scatterers=80),
)


@pytest.fixture(scope="module")
def serial():
    return evaluate(SHORT, LocalExecutor(1))


def test_rows_cover_every_method_and_back_end(serial):
    rows = serial.rows
    assert len(rows) == len(SHORT.methods) * len(SHORT.fusion)
    assert all(tuple(r) == RESULT_KEYS for r in rows)
    assert {(r["method"], r["fusion"]) for r in rows} == {(m, f) for m in SHORT.methods for f in SHORT.fusion}
    assert all(r["scene"] == "scene1" and r["frames"] == 6 for r in rows)
    json.dumps(rows, allow_nan=False)  # strict JSON: no NaN, undefined metrics are None


def test_velocity_ape_within_the_doppler_resolution(serial):
    # Kellner's fit of a static scene: well inside one Doppler bin (lambda / (2 T_chirps)).
    radar = SHORT.drive.radar
    bin_mps = radar.wavelength_m / (2 * radar.chirps_duration_s)
    for method in ("yuan", "kellner"):
        row = next(r for r in serial.rows if r["method"] == method)
        assert row["valid_frames"] == 6
        assert row["ape_vx_mps"] < bin_mps / 4 and row["ape_vy_mps"] < bin_mps / 4, (method, row)


def test_undefined_windows_are_none_and_short_trajectories_are_close(serial):
    for row in serial.rows:
        assert row["rte100_m"] is None and row["rte300_m"] is None  # 7 poses: no 100-frame window
        if row["method"] in ("yuan", "kellner"):
            # 6 frames x 18.5 ms at ~10 m/s = 1.1 m of travel; the error is a few centimetres
            assert 0 <= row["ate_unaligned_m"] < 0.05, row


def test_a_method_without_valid_frames_gets_rows_with_the_reason(serial):
    ndt = [r for r in serial.rows if r["method"] == "ndt"]
    if all(r["valid_frames"] == 0 for r in ndt):
        assert all("valid estimate" in r["error"] and r["ate_unaligned_m"] is None for r in ndt)
    else:
        assert all(r["error"] is None or "alignment" in r["error"] for r in ndt)


def test_same_seed_same_rows_and_workers_do_not_matter(serial):
    again = evaluate(SHORT, LocalExecutor(2))
    assert rows_equal(serial.rows, again.rows)


def test_another_seed_changes_the_noise(serial):
    other = evaluate(
        EvaluationConfig(**{**SHORT.__dict__, "seed": 1, "methods": ("kellner",)}), LocalExecutor(1)
    )
    ours = [r for r in serial.rows if r["method"] == "kellner"]
    assert other.rows[0]["ape_vx_mps"] != ours[0]["ape_vx_mps"]


def test_dask_local_cluster_gives_the_serial_rows(serial):
    pytest.importorskip("distributed")
    with DaskExecutor(n_workers=2) as executor:
        result = evaluate(SHORT, executor)
    assert rows_equal(serial.rows, result.rows)


def test_executor_options_are_exclusive():
    with pytest.raises(ConfigError, match="not both"):
        make_executor(dask_workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ConfigError, match="workers"):
        make_executor(workers=0)
    assert isinstance(make_executor(2), LocalExecutor)


def test_outputs(serial, tmp_path):
    out = tmp_path / "results"
    paths = write_outputs(serial, out)
    rows = json.loads((out / "results.json").read_text())
    assert rows_equal(rows, serial.rows)
    tum = out / "trajectories" / "scene1" / "yuan__gtsam-batch__smoothed.tum"
    traj = Trajectory.from_tum(tum)
    assert len(traj) == 7
    cov = np.loadtxt(tum.with_suffix(".cov"))
    assert cov.shape == (7, 37)
    np.testing.assert_allclose(cov[:, 0], traj.times_s)
    c = cov[:, 1:].reshape(7, 6, 6)
    assert np.allclose(c, np.transpose(c, (0, 2, 1))) and np.all(np.linalg.eigvalsh(c[1:]) > 0)
    truth = Trajectory.from_tum(out / "trajectories" / "scene1" / "yuan__ground_truth.tum")
    np.testing.assert_allclose(traj.times_s, truth.times_s)
    report = (out / "report.md").read_text()
    for png in ("scene1_trajectories.png", "scene1_velocity_error.png", "scene1_error_distribution.png"):
        assert (out / png).stat().st_size > 10_000 and f"({png})" in report
    estimates = json.loads((out / "estimates" / "scene1__yuan.json").read_text())
    assert len(estimates) == 6 and "error" in estimates[0]
    assert all(p.exists() for p in paths)


def test_tables(serial):
    text = format_tables(serial)
    assert (
        "Table V (scene 1)" in text
        and "6 frames" in text
        and "APE vx (m/s)" in text
        and "RTE 300 frames (m)" in text
    )
    kellner = next(r for r in serial.rows if r["method"] == "kellner" and r["fusion"] == "dead-reckoning")
    assert f"{kellner['ape_vx_mps']:.3f} / 0.52" in text
    assert "gtsam-batch" in format_rows(serial)
    with pytest.raises(ConfigError, match="did not run"):
        format_tables(serial, fusion="ekf")


def test_config_errors_name_what_was_expected():
    with pytest.raises(ConfigError, match="frames"):
        EvaluationConfig(frames=1)
    with pytest.raises(ConfigError, match="distinct"):
        EvaluationConfig(methods=("yuan", "yuan"))
    with pytest.raises(ConfigError, match="unknown estimator 'nope'"):
        evaluate(EvaluationConfig(scenes=("scene1",), methods=("nope",)), LocalExecutor(1))
    with pytest.raises(ConfigError, match=r"has \d+ frames"):
        evaluate(EvaluationConfig(scenes=("scene1",), frames=100_000), LocalExecutor(1))


def test_cli_evaluate(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["evaluate", "--scene", "scene1", "--frames", "3", "--start-frame", "50", "--methods", "kellner"]
    argv += ["--fusion", "dead-reckoning", "--out", str(out), "--workers", "1", "--quiet", "--no-figures"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| APE vx (m/s) |" in printed and "1 rows" in printed
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 1 and math.isfinite(rows[0]["ape_vx_mps"])


def test_cli_evaluate_reports_a_range_that_does_not_fit(tmp_path, capsys):
    argv = ["evaluate", "--scene", "scene1", "--frames", "999999", "--out", str(tmp_path / "x"), "--quiet"]
    assert main(argv) == 2
    assert "has" in capsys.readouterr().err


class _NoJobs:
    """An executor that refuses to run chunk jobs (the fusion stage may run, serially)."""

    def map(self, fn, items, progress=False, desc=""):
        items = list(items)
        if fn.__name__ == "run_chunk" and items:
            pytest.fail(f"{len(items)} chunk jobs ran although their results were cached")
        return [fn(x) for x in items]


def test_cached_chunks_are_reused(serial, tmp_path):
    first = evaluate(SHORT, LocalExecutor(1), cache_dir=tmp_path / "cache")
    assert len(list((tmp_path / "cache").glob("chunk-*.npz"))) == 2
    again = evaluate(SHORT, _NoJobs(), cache_dir=tmp_path / "cache")
    assert rows_equal(first.rows, serial.rows) and rows_equal(again.rows, serial.rows)

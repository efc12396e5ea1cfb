"""Monte Carlo results read back from disk: load_result and MonteCarloResult.from_json."""

import json

import numpy as np
import pytest

from radar_odom.errors import DataFormatError
from radar_odom.montecarlo import MonteCarloResult, format_table, load_result, run_case, write_outputs


def _rows_equal(a, b):
    """Rows equal field by field, NaN equal to NaN."""
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.point, x.point_index, x.trial, x.method, x.valid, x.n_detections, x.reason) == (
            y.point, y.point_index, y.trial, y.method, y.valid, y.n_detections, y.reason
        )
        np.testing.assert_array_equal(x.truth + x.error + (x.nees, x.time_s), y.truth + y.error + (y.nees, y.time_s))


@pytest.fixture(scope="module", params=["A", "B"])
def stored_run(request, tmp_path_factory):
    """A small run (case A: one point; case B: one point of a sweep, fewer targets) and its folder."""
    if request.param == "A":
        result = run_case("A", trials=2, seed=1, workers=1, n_targets=8, methods=("yuan", "kellner"))
    else:
        result = run_case("B", trials=1, seed=0, workers=1, points=["60%"], n_targets=8)
    out = tmp_path_factory.mktemp("mc_io") / request.param
    write_outputs(result, out)
    return result, out


def test_load_result_restores_the_run(stored_run):
    result, out = stored_run
    loaded = load_result(out)
    assert loaded.to_json() == json.loads((out / "results.json").read_text())
    assert (loaded.case, loaded.trials, loaded.seed, loaded.methods) == (
        result.case, result.trials, result.seed, result.methods
    )
    assert (loaded.selected_points, loaded.n_targets_override) == (result.selected_points, result.n_targets_override)
    assert loaded.command == result.command
    assert [(p.label, p.index, p.value) for p in loaded.points] == [(p.label, p.index, p.value) for p in result.points]
    _rows_equal(loaded.rows, result.rows)
    assert format_table(loaded) == format_table(result)


def test_load_result_takes_the_file_and_works_without_trials(stored_run, tmp_path):
    result, out = stored_run
    assert load_result(out / "results.json").to_json() == result.to_json()
    alone = tmp_path / "results.json"
    alone.write_text((out / "results.json").read_text())
    loaded = load_result(alone)
    assert loaded.rows == ()
    assert format_table(loaded) == format_table(result)  # the summaries need no rows


def test_from_json_keeps_nan_statistics(stored_run):
    result, _ = stored_run
    data = result.to_json()
    loaded = MonteCarloResult.from_json(data)
    restored = loaded.points[0].methods[result.methods[-1]]
    original = result.points[0].methods[result.methods[-1]]
    for axis, stats in original.axes.items():
        np.testing.assert_array_equal(list(vars(restored.axes[axis]).values()), list(vars(stats).values()))


def test_load_result_missing_file(tmp_path):
    with pytest.raises(DataFormatError, match="no results.json there"):
        load_result(tmp_path)


def test_load_result_not_json(tmp_path):
    (tmp_path / "results.json").write_text("{not json")
    with pytest.raises(DataFormatError, match=r"results.json: cannot read it as JSON"):
        load_result(tmp_path)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(case="F"), r"results.json: case must be one of A, B, C, D, E, got 'F'"),
        (lambda d: d["points"][0].update(label="5%"), r"results.json: unknown point '5%' for case [AB]"),
        (lambda d: d.pop("seed"), r"results.json: not the layout of a results.json \(KeyError: 'seed'\)"),
    ],
)
def test_load_result_bad_layout(stored_run, tmp_path, edit, match):
    data = json.loads((stored_run[1] / "results.json").read_text())
    edit(data)
    (tmp_path / "results.json").write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match=match):
        load_result(tmp_path)


def test_load_result_bad_trials(stored_run, tmp_path):
    (tmp_path / "results.json").write_text((stored_run[1] / "results.json").read_text())
    (tmp_path / "trials.json").write_text(json.dumps([{"point": "A"}]))
    with pytest.raises(DataFormatError, match=r"trials.json: not the layout of trials.json \(KeyError"):
        load_result(tmp_path)

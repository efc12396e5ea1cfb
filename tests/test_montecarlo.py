"""Monte Carlo cases: seeding, the executor, summaries, outputs and the yuan errors on case A."""

import dataclasses
import json
import math

import numpy as np
import pytest

from radar_odom.errors import ConfigError
from radar_odom.montecarlo import (
    CASES,
    SweepPoint,
    TrialRow,
    TrialSpec,
    map_trials,
    run_case,
    run_trial,
    summarize,
    write_outputs,
)
from radar_odom.radar import RadarConfig

AXES = ("vx", "vy", "vz", "wx", "wy", "wz")


@pytest.fixture(scope="module")
def case_a_serial():
    return run_case("A", trials=3, seed=0, workers=1)


@pytest.fixture(scope="module")
def case_a_pool():
    return run_case("A", trials=3, seed=0, workers=2)


@pytest.fixture(scope="module")
def case_a_outputs(case_a_serial, tmp_path_factory):
    out = tmp_path_factory.mktemp("mc") / "case_a"  # not yet there: write_outputs creates it
    return out, write_outputs(case_a_serial, out)


def _reproducible(rows):
    """Every field of the rows except the wall time, NaN-safe."""
    table = [(r.point, r.point_index, r.trial, r.method, r.valid, r.n_detections, r.reason) for r in rows]
    numbers = np.array([r.truth + r.error + (r.nees,) for r in rows])
    return table, numbers


def _square(x):
    return x * x


def _fail_on_three(x):
    if x == 3:
        raise ConfigError("trial 3 failed")
    return x


# -- cases and seeding -------------------------------------------------------------------


def test_cases_hold_the_paper_sweeps():
    assert list(CASES) == ["A", "B", "C", "D", "E"]
    assert [(p.n_targets, p.moving_fraction, p.snr_db, p.array_size) for p in CASES["A"].points] == [(50, 0.0, 20.0, 8)]
    assert [p.moving_fraction for p in CASES["B"].points] == [0.1, 0.2, 0.4, 0.6]
    assert {p.n_targets for p in CASES["B"].points} == {500}
    assert [p.array_size for p in CASES["C"].points] == [4, 6, 8, 12, 16]
    d = CASES["D"].points
    assert [p.n_targets for p in d[:-1]] == [10, 20, 50, 100, 200, 500, 1000]
    assert d[-1].label == "extreme" and d[-1].n_targets == 10_000 and d[-1].value is None
    np.testing.assert_allclose(d[-1].velocity_mps, [5.0, 15.0, 2.0], rtol=1e-12)  # [18, 54, 7.2] km/h
    assert [p.snr_db for p in CASES["E"].points] == [-5, 0, 5, 10, 15, 20]
    assert {p.n_targets for p in CASES["E"].points} == {50}


def test_trial_generators_depend_on_seed_point_and_trial():
    point, radar = CASES["A"].points[0], RadarConfig()

    def first_draws(seed, p, k):
        draw, noise = TrialSpec(seed, p, k, point, radar, ("yuan",)).generators()
        return draw.random(), noise.random()

    base = first_draws(0, 0, 0)
    assert first_draws(0, 0, 0) == base
    assert base[0] != base[1]  # the draw and the noise streams are independent
    for other in (first_draws(1, 0, 0), first_draws(0, 1, 0), first_draws(0, 0, 1)):
        assert other[0] != base[0] and other[1] != base[1]


def test_fixed_velocity_replaces_the_drawn_one_and_keeps_the_rates():
    radar = RadarConfig()
    drawn = run_trial(TrialSpec(3, 0, 0, SweepPoint("drawn", 8), radar, ("yuan",)))[0]
    fixed = run_trial(TrialSpec(3, 0, 0, SweepPoint("fixed", 8, velocity_mps=(5.0, 15.0, 2.0)), radar, ("yuan",)))[0]
    assert fixed.truth[:3] == (5.0, 15.0, 2.0)
    assert drawn.truth[:3] != (5.0, 15.0, 2.0)
    assert fixed.truth[3:] == drawn.truth[3:]


# -- executor ----------------------------------------------------------------------------


@pytest.mark.parametrize("workers", [1, 2])
def test_map_trials_keeps_the_order(workers):
    assert map_trials(_square, range(7), workers=workers) == [x * x for x in range(7)]


@pytest.mark.parametrize("workers", [1, 2])
def test_map_trials_reraises_a_trial_error(workers):
    with pytest.raises(ConfigError, match="trial 3 failed"):
        map_trials(_fail_on_three, range(6), workers=workers)


def test_workers_give_identical_results(case_a_serial, case_a_pool):
    serial, pool = _reproducible(case_a_serial.rows), _reproducible(case_a_pool.rows)
    assert serial[0] == pool[0]
    np.testing.assert_array_equal(serial[1], pool[1])
    assert [r.trial for r in case_a_serial.rows] == [0, 1, 2]
    assert len({r.truth for r in case_a_serial.rows}) == 3  # every trial draws its own scene
    s, p = case_a_serial.points[0].methods["yuan"], case_a_pool.points[0].methods["yuan"]
    assert s.axes == p.axes and s.nees_mean == p.nees_mean


def test_trial_k_does_not_depend_on_the_number_of_trials(case_a_serial):
    longer = run_case("A", trials=5, seed=0, workers=2)
    assert len(longer.rows) == 5
    first, prefix = _reproducible(case_a_serial.rows), _reproducible(longer.rows[:3])
    assert first[0] == prefix[0]
    np.testing.assert_array_equal(first[1], prefix[1])
    assert longer.rows[3].truth not in {r.truth for r in case_a_serial.rows}


# -- summaries ---------------------------------------------------------------------------


def _row(trial, error, valid=True, nees=6.0, time_s=0.1):
    return TrialRow("p", 0, trial, "m", valid, 10, (0.0,) * 6, tuple(error), nees, time_s)


def test_summarize_excludes_and_counts_invalid_trials():
    errors = np.array([[0.1, -0.2, 0.0, 1.0, 2.0, -3.0], [-0.3, 0.2, 0.4, 1.0, -2.0, 1.0], [0.2, 0.0, -0.1, 4.0, 0.0, 0.0]])
    rows = [_row(k, e, nees=n) for k, (e, n) in enumerate(zip(errors, [2.0, 4.0, 12.0]))]
    rows.append(_row(3, [math.nan] * 6, valid=False, nees=math.nan, time_s=0.5))
    s = summarize(rows)
    assert (s.n_valid, s.n_invalid) == (3, 1)
    for j, axis in enumerate(AXES):
        e = errors[:, j]
        assert s.axes[axis].mean_abs == pytest.approx(np.mean(np.abs(e)), rel=1e-12)
        assert s.axes[axis].var == pytest.approx(np.var(e, ddof=1), rel=1e-12)
        assert s.axes[axis].rmse == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12)
        assert s.axes[axis].median_abs == pytest.approx(np.median(np.abs(e)), rel=1e-12)
    assert s.nees_mean == pytest.approx(6.0) and s.nees_median == pytest.approx(4.0)
    assert s.time_median_s == pytest.approx(0.1)


def test_summarize_with_no_valid_trial_is_all_nan():
    s = summarize([_row(0, [math.nan] * 6, valid=False, nees=math.nan)])
    assert (s.n_valid, s.n_invalid) == (0, 1)
    assert all(math.isnan(s.axes[a].mean_abs) for a in AXES) and math.isnan(s.nees_mean)
    assert s.to_json()["vx"]["rmse"] is None


# -- case A: accuracy and outputs --------------------------------------------------------


def test_yuan_errors_are_small_on_case_a(case_a_serial):
    summary = case_a_serial.points[0].methods["yuan"]
    assert summary.n_valid == 3 and summary.n_invalid == 0
    for axis in ("vx", "vy", "vz"):
        assert summary.axes[axis].mean_abs < 0.05, axis
    for axis in ("wx", "wy", "wz"):
        assert summary.axes[axis].mean_abs < 0.5, axis
    assert math.isfinite(summary.nees_mean) and summary.nees_mean > 0
    assert summary.time_median_s > 0


def test_results_json_schema(case_a_outputs):
    out, written = case_a_outputs
    assert {p.name for p in written} >= {"results.json", "trials.json", "table.md"}
    data = json.loads((out / "results.json").read_text())
    assert (data["case"], data["trials"], data["seed"]) == ("A", 3, 0)
    settings = data["settings"]
    assert settings["radar"]["carrier_hz"] == 77e9 and settings["radar"]["n_chirps"] == 256
    assert settings["snr_db"] == 20.0 and settings["n_targets"] == 50 and settings["array"] == "8x8"
    yuan = data["methods"]["yuan"]
    for axis in AXES:
        assert set(yuan[axis]) == {"mean_abs", "var", "rmse", "median_abs"}
        assert all(isinstance(v, float) and math.isfinite(v) for v in yuan[axis].values()), axis
    assert yuan["n_valid"] + yuan["n_invalid"] == 3
    for key in ("nees_mean", "nees_median", "time_median_s"):
        assert math.isfinite(yuan[key]), key
    assert len(data["points"]) == 1
    assert data["points"][0]["label"] == "A" and data["points"][0]["methods"] == data["methods"]
    rows = json.loads((out / "trials.json").read_text())
    assert [(r["trial"], r["method"]) for r in rows] == [(0, "yuan"), (1, "yuan"), (2, "yuan")]
    assert set(rows[0]["error"]) == set(AXES)


def test_table_has_the_method_column_and_the_command(case_a_outputs):
    out, _ = case_a_outputs
    lines = (out / "table.md").read_text().splitlines()
    assert "radar-odom montecarlo A --trials 3 --seed 0 --methods yuan" in lines[0]
    header = next(line for line in lines if line.startswith("| component"))
    assert "yuan: mean abs error; variance" in header
    assert any(line.startswith("| vx [mm/s") for line in lines)
    assert any(line.startswith("| wz [rad/s") for line in lines)


def test_figures_are_pngs(case_a_outputs):
    out, written = case_a_outputs
    pngs = [p for p in written if p.suffix == ".png"]
    assert {p.name for p in pngs} == {"velocity_errors.png", "rotation_errors.png"}
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


# -- a restricted sweep ------------------------------------------------------------------


def test_case_b_one_point_with_few_targets(tmp_path):
    result = run_case("B", trials=2, seed=0, workers=1, points=["60%"], n_targets=50)
    assert [p.label for p in result.points] == ["60%"]
    assert result.points[0].settings["n_targets"] == 50
    assert result.points[0].settings["moving_fraction"] == 0.6
    assert {r.point_index for r in result.rows} == {3}  # seeds from the index in the full case
    assert "--points=60% --targets 50" in result.command
    written = write_outputs(result, tmp_path / "b")
    data = json.loads((tmp_path / "b" / "results.json").read_text())
    assert "methods" not in data and [p["label"] for p in data["points"]] == ["60%"]
    assert data["points"][0]["methods"]["yuan"]["n_valid"] + data["points"][0]["methods"]["yuan"]["n_invalid"] == 2
    table = (tmp_path / "b" / "table.md").read_text()
    assert "| 60% |" in table and "yuan vx [m/s]" in table
    assert "mean_abs_error.png" in {p.name for p in written}


# -- bad input fails fast ----------------------------------------------------------------


class _Never:
    def map(self, *args, **kwargs):
        pytest.fail("a trial ran before the arguments were checked")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"case": "F"}, r"case must be one of A, B, C, D, E, got 'F'"),
        ({"methods": ["yuan", "no-such-method"]}, r"unknown estimator 'no-such-method'; registered: .*yuan"),
        ({"methods": "yuan"}, r"sequence of names"),
        ({"trials": 0}, r"trials must be a positive integer, got 0"),
        ({"seed": -1}, r"seed must be a non-negative integer, got -1"),
        ({"workers": 0}, r"workers must be a positive integer or None, got 0"),
        ({"case": "B", "points": ["5%"]}, r"unknown point\(s\) '5%' for case B; expected some of: 10%, 20%"),
        ({"case": "D", "n_targets": 5}, r"cannot be overridden in case D"),
    ],
)
def test_bad_arguments_fail_before_any_trial(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        run_case(**{"case": "A", "trials": 1, **kwargs}, executor=_Never())


def test_write_outputs_needs_an_existing_parent(case_a_serial, tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        write_outputs(case_a_serial, tmp_path / "missing" / "out")


def test_result_is_frozen(case_a_serial):
    with pytest.raises(dataclasses.FrozenInstanceError):
        case_a_serial.trials = 4


def test_summary_consistency_fields_by_hand():
    """Velocity NEES mean and its share above chi2(3)'s 99 % point over valid rows; the rotation
    NEES over the rows that claim it, and the share that do."""
    import math

    from radar_odom.montecarlo import TrialRow, summarize

    def row(valid, nv, nw):
        err = tuple([0.001] * 6) if valid else tuple([math.nan] * 6)
        return TrialRow("p", 0, 0, "yuan", valid, 10, tuple([0.0] * 6), err, 1.0, 0.1, "", nv, nw)

    s = summarize([row(True, 1.0, 2.0), row(True, 2.0, math.nan), row(True, 30.0, 4.0), row(False, math.nan, math.nan)])
    assert s.nees_velocity_mean == pytest.approx(11.0)
    assert s.velocity_nees_above_99 == pytest.approx(1 / 3)
    assert s.nees_rotation_mean == pytest.approx(3.0)
    assert s.rotation_claimed_fraction == pytest.approx(2 / 3)

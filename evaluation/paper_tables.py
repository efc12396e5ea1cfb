"""The Monte Carlo results next to the paper's (Tables II, III, Figs. 5-7, case D extreme).

Reads the ``results.json`` files that ``radar-odom montecarlo`` wrote under
``evaluation/results/montecarlo/<CASE>`` and prints markdown tables with the paper's
published figures beside them. The paper's figures are reference data quoted from
Yuan et al. 2023 (via METHOD.md section 5); every other number is read from the results.

    python evaluation/paper_tables.py [--results evaluation/results/montecarlo]

Writes ``evaluation/results/paper_tables.md`` and prints the same text.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _bench import write_result  # noqa: E402

# Yuan et al. 2023 (METHOD.md section 5): mean error, in m/s or rad/s.
PAPER_A = {
    "proposed": {"vx": 1.5e-3, "vy": 4.0e-3, "vz": 4.2e-3, "wx": 0.0348, "wy": 0.0609, "wz": 0.0515},
    "modified DOA": {"vx": 46e-3, "vy": 51.2e-3, "vz": 64.8e-3},
}
PAPER_B = {  # moving share -> axis -> value [m/s]
    "proposed": {"10%": {"vx": 0.0118, "vy": 0.0181, "vz": 0.0234}, "20%": {"vx": 0.7721},
                 "40%": {"vx": 1.3706}, "60%": {"vx": 1.5486, "vy": 1.7612, "vz": 1.0407}},
    "modified DOA": {"10%": {"vx": 0.1366, "vy": 0.0494, "vz": 0.0612}, "20%": {"vx": 0.9086},
                     "40%": {"vx": 1.4939}, "60%": {"vx": 1.6763, "vy": 1.7585, "vz": 1.0586}},
}
PAPER_D_EXTREME_KMH = {"vx": 0.17, "vy": 0.97, "vz": 1.15}
VEL, ROT = ("vx", "vy", "vz"), ("wx", "wy", "wz")


def _load(root: Path, case: str) -> dict | None:
    path = root / case / "results.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _value(point: dict, method: str, axis: str, stat: str = "mean_abs") -> float:
    m = point["methods"].get(method)
    if m is None or m.get(axis) is None or m[axis].get(stat) is None:
        return math.nan
    return float(m[axis][stat])


def _fmt(x: float, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x * scale:.{digits}f}"


def _methods(result: dict) -> list[str]:
    return list(result["settings"]["methods"])


def table_a(result: dict) -> list[str]:
    methods = _methods(result)
    point = result["points"][0]
    head = "| axis | paper: proposed | paper: modified DOA | " + " | ".join(f"radar_odom `{m}`" for m in methods) + " |"
    rows = [head, "|---|" + "---:|" * (2 + len(methods))]
    for axis in VEL + ROT:
        scale, digits, unit = (1e3, 2, "mm/s") if axis in VEL else (1.0, 4, "rad/s")
        paper = [PAPER_A["proposed"].get(axis, math.nan), PAPER_A["modified DOA"].get(axis, math.nan)]
        ours = [_value(point, m, axis) for m in methods]
        rows.append(
            f"| {axis} [{unit}] | " + " | ".join(_fmt(x, scale, digits) for x in paper + ours) + " |"
        )
    nees = [point["methods"][m].get("nees_mean") for m in methods]
    rows.append("| NEES mean (consistent: number of estimated components, 6 or 3) | - | - | " + " | ".join(_fmt(x if x is not None else math.nan, 1, 1) for x in nees) + " |")
    return [f"Case A (Table II, Fig. 5): mean absolute error, {result['trials']} trials, seed {result['seed']}.", "", *rows]


def table_b(result: dict) -> list[str]:
    methods = _methods(result)
    head = "| moving | axis | paper: proposed | paper: modified DOA | " + " | ".join(f"`{m}`" for m in methods) + " |"
    rows = [head, "|---|---|" + "---:|" * (2 + len(methods))]
    for point in result["points"]:
        label = point["label"]
        for axis in VEL:
            paper = [PAPER_B[k].get(label, {}).get(axis, math.nan) for k in ("proposed", "modified DOA")]
            ours = [_value(point, m, axis) for m in methods]
            rows.append(f"| {label} | {axis} | " + " | ".join(_fmt(x, 1, 4) for x in paper + ours) + " |")
    return [f"Case B (Table III): mean absolute velocity error [m/s], 500 targets, {result['trials']} trials per row, seed {result['seed']}.", "", *rows]


def table_sweep(result: dict, title: str) -> list[str]:
    methods = _methods(result)
    # A method's columns: the components it estimates somewhere in the sweep.
    columns = [
        (m, a)
        for m in methods
        for a in VEL + ROT
        if any(not math.isnan(_value(p, m, a)) for p in result["points"])
    ]
    cols = [f"`{m}` {a}" for m, a in columns]
    rows = ["| point | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for point in result["points"]:
        cells = [
            _fmt(_value(point, m, a), 1e3, 2) if a in VEL else _fmt(_value(point, m, a), 1, 4) for m, a in columns
        ]
        rows.append(f"| {point['label']} | " + " | ".join(cells) + " |")
    return [f"{title}: mean absolute error, velocity [mm/s], rates [rad/s]; {result['trials']} trials per row, seed {result['seed']}.", "", *rows]


def table_extreme(result: dict) -> list[str]:
    point = result["points"][0]
    rows = ["| axis | paper: proposed [km/h] | radar_odom `yuan` [km/h] | radar_odom `yuan` [mm/s] |", "|---|---:|---:|---:|"]
    summary = point["methods"]["yuan"]
    for axis in VEL:
        ours = _value(point, "yuan", axis)
        if math.isnan(ours):
            rows.append(f"| {axis} | {PAPER_D_EXTREME_KMH[axis]:.2f} | invalid | invalid |")
        else:
            rows.append(f"| {axis} | {PAPER_D_EXTREME_KMH[axis]:.2f} | {ours * 3.6:.4f} | {ours * 1e3:.2f} |")
    return [
        f"Case D extreme (10 000 targets, v = [18, 54, 7.2] km/h): mean absolute error, {result['trials']} trials, "
        f"seed {result['seed']}; `yuan` valid in {summary['n_valid']} of {summary['n_valid'] + summary['n_invalid']}.",
        "",
        *rows,
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=HERE / "results" / "montecarlo")
    args = parser.parse_args()
    parts: list[str] = []
    builders = [
        ("A", table_a),
        ("B", table_b),
        ("C", lambda r: table_sweep(r, "Case C (Fig. 6), 500 static targets, array size")),
        ("D", lambda r: table_sweep(r, "Case D (Fig. 7), number of static targets, SNR 20 dB")),
        ("D-extreme", table_extreme),
        ("E", lambda r: table_sweep(r, "Case E, 50 static targets, SNR")),
    ]
    for case, build in builders:
        result = _load(args.results, case)
        if result is None:
            continue
        parts += [f"Command: `{result.get('command', '')}`", "", *build(result), ""]
    write_result("paper_tables.md", "\n".join(parts))


if __name__ == "__main__":
    main()

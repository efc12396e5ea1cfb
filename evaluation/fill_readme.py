"""Refresh the generated sections of README.md from the files under evaluation/results/.

    python evaluation/fill_readme.py

Each section sits between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->`` in the README
and is replaced by the text of a file a repository command wrote (see :data:`SECTIONS`);
nothing in those sections is typed by hand. Sections whose file is missing are left alone.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
README = HERE.parent / "README.md"
RESULTS = HERE / "results"


def _evaluate_tables(folder: Path) -> str | None:
    path = folder / "results.json"
    if not path.is_file():
        return None
    from radar_odom.report import format_rows, format_tables

    rows = json.loads(path.read_text())
    settings = json.loads((folder / "settings.json").read_text())
    cmd = settings["command_equivalent"]
    head = (
        f"`{folder.relative_to(HERE.parent).as_posix()}/`: scenes {', '.join(s['label'] for s in settings['scenes'])}, "
        f"{cmd['frames']} frames from frame {cmd['start_frame']}, seed {cmd['seed']}; "
        f"wall time {settings['wall_s']:.0f} s on {settings['machine']['cpus']} cores "
        f"(Python {settings['machine']['python']})."
    )
    if settings.get("simulate_s", 0.0) > settings["wall_s"]:
        # Simulation time above the wall time: the chunks' estimates came from --cache.
        head += (
            f" The frames' estimates came from the chunk cache (`--cache`); simulating them took "
            f"{settings['simulate_s']:.0f} s of worker time when they were made."
        )
    return (
        f"{head}\n\n{format_tables(rows)}\n<details><summary>Every method and fusion back end "
        f"(results.json)</summary>\n\n{format_rows(rows)}\n</details>"
    )


SECTIONS = {
    "paper-tables": lambda: _read(RESULTS / "paper_tables.md"),
    "ablation": lambda: _read(RESULTS / "ablation_estimator.md"),
    "bench-estimator": lambda: _read(RESULTS / "bench_estimator.md"),
    "evaluate-default": lambda: _evaluate_tables(RESULTS / "evaluate" / "default"),
    "evaluate-sequence-105": lambda: _evaluate_tables(RESULTS / "evaluate" / "sequence_105"),
    "fusion-accuracy": lambda: _read_tables(RESULTS / "fusion_accuracy.md"),
    "bench-online": lambda: _online_tables(),
    "bench-fusion": lambda: _read_tables(RESULTS / "bench_fusion.md"),
    "fusion-checks": lambda: _read_tables(RESULTS / "fusion" / "fusion_checks.md"),
    "fusion-checks-105": lambda: _read_tables(RESULTS / "fusion" / "fusion_checks_sequence_105.md"),
    "fusion-prior-sweep": lambda: _read_tables(RESULTS / "fusion" / "fusion_prior_sweep.md"),
    "imu-error-budget": lambda: _read_tables(RESULTS / "fusion" / "imu_error_budget.md"),
    "presets": lambda: _read_tables(RESULTS / "mimo" / "presets.md"),
    "mimo-checks": lambda: _read_tables(RESULTS / "mimo" / "mimo_checks.md"),
    "linear-array-checks": lambda: _read_tables(RESULTS / "mimo" / "linear_array_checks.md"),
}
"""Section name -> function giving its text (None: leave the section as it is)."""


def _read(path: Path) -> str | None:
    return path.read_text().strip() if path.is_file() else None


def _online_tables() -> str | None:
    """The online benchmark's rows of every back end it was run with, as one table."""
    tables = [t for t in (_read_tables(p) for p in sorted(RESULTS.glob("bench_online*.md"))) if t]
    if not tables:
        return None
    head = tables[0].splitlines()[:2]
    rows = [ln for t in tables for ln in t.splitlines()[2:] if ln.startswith("|")]
    return "\n".join(head + rows)


def _read_tables(path: Path) -> str | None:
    """The markdown tables of a result file (its title and command lines are left out: the
    README names the command next to the section)."""
    if not path.is_file():
        return None
    lines = path.read_text().strip().splitlines()
    keep = [ln for ln in lines if ln.startswith("|") or ln.startswith("Over ") or not ln.strip()]
    text = "\n".join(keep).strip()
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text


def main() -> int:
    text = README.read_text()
    for name, make in SECTIONS.items():
        start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
        if start not in text or end not in text:
            print(f"README has no section {name}", file=sys.stderr)
            continue
        body = make()
        if body is None:
            print(f"{name}: no results, left as it is")
            continue
        i, j = text.index(start) + len(start), text.index(end)
        text = text[:i] + "\n" + body.strip() + "\n" + text[j:]
        print(f"{name}: filled")
    README.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

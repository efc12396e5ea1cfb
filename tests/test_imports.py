"""The estimator package's import structure: a complete registry, and no estimator imports another."""

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import radar_odom.egomotion

EGOMOTION = Path(radar_odom.egomotion.__file__).resolve().parent
ESTIMATOR_MODULES = {"yuan", "kellner", "modified_doa", "ndt"}
"""Modules that define registered estimators."""
STAGE_MODULES = {"base", "cells", "pointcloud", "robust", "rotation", "translation", "yuan_config"}
"""Modules the estimators share; they import no estimator module."""


def _egomotion_imports(path: Path) -> set[str]:
    """Names of the radar_odom.egomotion modules that ``path`` imports (at any level)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[:2] == ["radar_odom", "egomotion"] and len(parts) > 2 and (EGOMOTION / f"{parts[2]}.py").exists():
                out.add(parts[2])
    return out


def test_registry_complete_after_importing_the_package():
    code = (
        "import radar_odom.egomotion\n"
        "from radar_odom.egomotion.base import ESTIMATORS\n"
        "print(' '.join(sorted(ESTIMATORS)))\n"
    )
    names = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    for name in ("yuan", "yuan-pattern-search", "yuan-paper", "kellner", "modified-doa", "ndt"):
        assert name in names
    # importing the top-level package is enough too
    code = "import radar_odom\nfrom radar_odom.egomotion.base import ESTIMATORS\nprint(' '.join(sorted(ESTIMATORS)))\n"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split() == names


def test_every_module_is_classified():
    modules = {p.stem for p in EGOMOTION.glob("*.py")} - {"__init__"}
    assert modules == ESTIMATOR_MODULES | STAGE_MODULES


def test_estimators_import_stage_modules_only():
    for path in sorted(EGOMOTION.glob("*.py")):
        if path.stem == "__init__":
            continue
        imported = _egomotion_imports(path) - {path.stem}
        bad = imported & ESTIMATOR_MODULES
        assert not bad, f"egomotion/{path.name} imports the estimator module(s) {sorted(bad)}"


def test_no_import_cycle():
    graph = {p.stem: _egomotion_imports(p) - {p.stem} for p in EGOMOTION.glob("*.py") if p.stem != "__init__"}
    state: dict[str, int] = {}

    def visit(node, trail):
        state[node] = 1
        for nxt in graph.get(node, ()):
            assert state.get(nxt) != 1, f"import cycle: {' -> '.join(trail + [node, nxt])}"
            if nxt not in state:
                visit(nxt, trail + [node])
        state[node] = 2

    for node in graph:
        if node not in state:
            visit(node, [])


def test_moved_names_still_importable_from_their_old_modules():
    yuan = importlib.import_module("radar_odom.egomotion.yuan")
    cells = importlib.import_module("radar_odom.egomotion.cells")
    for name in ("CellConfig", "CellExtractionError", "DetectedCells", "measure_cells"):
        assert getattr(yuan, name) is getattr(cells, name)
        assert name in yuan.__all__
    kellner = importlib.import_module("radar_odom.egomotion.kellner")
    robust = importlib.import_module("radar_odom.egomotion.robust")
    for name in ("RansacConfig", "ransac_doppler_fit"):
        assert getattr(kellner, name) is getattr(robust, name)
    assert kellner.fit_point_cloud is importlib.import_module("radar_odom.egomotion.pointcloud").fit_point_cloud
    assert kellner.partial_ego_motion is importlib.import_module("radar_odom.egomotion.base").partial_ego_motion
    assert yuan.YuanConfig is importlib.import_module("radar_odom.egomotion.yuan_config").YuanConfig

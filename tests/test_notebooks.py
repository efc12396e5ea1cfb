"""The example notebooks: committed without outputs, and each runs top to bottom.

The run tests execute every notebook in ``examples/`` with nbclient on a ``python3`` kernel
of this interpreter, with ``RADAR_ODOM_FAST=1`` (the notebooks' small settings) and the Agg
backend; a cell that raises fails the test with its traceback. They skip when nbclient,
nbformat or ipykernel is not installed.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
from conftest import SHARED_RADARSCENES

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))
EXPECTED = (
    "01_simulate_a_frame.ipynb",
    "02_ego_motion_from_one_frame.ipynb",
    "03_fusion.ipynb",
    "04_radarscenes.ipynb",
)
CELL_TIMEOUT_S = 600
"""Longest a single cell may run before the test fails [s]."""
REAL_SEQUENCE = SHARED_RADARSCENES / "sequence_105"


def _load_strip_outputs():
    pytest.importorskip("nbformat")
    spec = importlib.util.spec_from_file_location("strip_outputs", EXAMPLES / "strip_outputs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_four_notebooks_are_there():
    assert tuple(p.name for p in NOTEBOOKS) == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    nb = json.loads(path.read_text(encoding="utf-8"))
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert code, f"{path.name} has no code cells"
    for i, cell in enumerate(code):
        assert cell.get("outputs") == [], (
            f"{path.name}: code cell {i} has outputs (run examples/strip_outputs.py)"
        )
        assert cell.get("execution_count") is None, f"{path.name}: code cell {i} has an execution count"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_strip_outputs_leaves_committed_notebooks_unchanged(path):
    strip = _load_strip_outputs()
    import nbformat

    assert strip.is_stripped(nbformat.read(path, as_version=4))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_first_code_cell_has_the_fast_switch(path):
    nb = json.loads(path.read_text(encoding="utf-8"))
    first = next(c for c in nb["cells"] if c["cell_type"] == "code")
    assert 'os.environ.get("RADAR_ODOM_FAST", "0") == "1"' in "".join(first["source"])


def test_strip_outputs_removes_outputs_and_keeps_sources():
    strip = _load_strip_outputs()
    from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook, new_output

    cell = new_code_cell(
        "print(1)", execution_count=3, outputs=[new_output("stream", name="stdout", text="1\n")]
    )
    cell.metadata["execution"] = {"iopub.execute_input": "2024-01-01T00:00:00"}
    nb = new_notebook(cells=[new_markdown_cell("# title"), cell])
    nb.metadata["widgets"] = {"state": {}}
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    before = json.dumps(nb, sort_keys=True)

    out = strip.strip_notebook(nb)

    assert json.dumps(nb, sort_keys=True) == before  # the input is not modified
    assert not strip.is_stripped(nb) and strip.is_stripped(out)
    assert out.cells[1].outputs == [] and out.cells[1].execution_count is None and out.cells[1].metadata == {}
    assert [c.source for c in out.cells] == ["# title", "print(1)"]
    assert set(out.metadata) == {"kernelspec"}


@pytest.fixture
def notebook_env(tmp_path_factory, monkeypatch):
    """Environment of the kernel: small settings, Agg, one BLAS thread, a private scene cache,
    and a ``python3`` kernel spec that runs this interpreter (ahead of any user's spec)."""
    pytest.importorskip("nbclient")
    pytest.importorskip("nbformat")
    pytest.importorskip("ipykernel")
    jupyter_path = tmp_path_factory.mktemp("jupyter")
    spec_dir = jupyter_path / "kernels" / "python3"
    spec_dir.mkdir(parents=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (radar_odom tests)",
        "language": "python",
    }
    (spec_dir / "kernel.json").write_text(json.dumps(spec), encoding="utf-8")
    monkeypatch.setenv("JUPYTER_PATH", str(jupyter_path))
    monkeypatch.setenv("RADAR_ODOM_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    monkeypatch.setenv("RADAR_ODOM_CACHE", str(tmp_path_factory.mktemp("scene-cache")))
    monkeypatch.delenv("RADARSCENES_SEQUENCE", raising=False)
    return monkeypatch


def _execute(path: Path) -> None:
    import nbclient
    import nbformat

    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()  # raises CellExecutionError, with the cell's traceback, when a cell fails
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, errors


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, notebook_env):
    _execute(path)


@pytest.mark.slow
@pytest.mark.skipif(not REAL_SEQUENCE.is_dir(), reason=f"no RadarScenes sequence at {REAL_SEQUENCE}")
def test_radarscenes_notebook_on_a_real_sequence(notebook_env):
    notebook_env.setenv("RADARSCENES_SEQUENCE", str(REAL_SEQUENCE))
    _execute(EXAMPLES / "04_radarscenes.ipynb")

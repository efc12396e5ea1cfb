"""Strip outputs, execution counts and run metadata from notebooks before they are committed.

    python examples/strip_outputs.py                 # every notebook in examples/
    python examples/strip_outputs.py NB.ipynb ...    # the given notebooks
    python examples/strip_outputs.py --check         # exit 1 if any notebook is not stripped

A stripped notebook keeps its cells' sources and ids, and in its metadata only the kernel
spec and the language name, so that diffs show changes of content and nothing else.
"""

from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Sequence
from pathlib import Path

import nbformat

__all__ = ["is_stripped", "main", "strip_notebook"]

EXAMPLES = Path(__file__).resolve().parent
"""The folder of the example notebooks (this script's folder)."""
KEPT_NOTEBOOK_METADATA = ("kernelspec", "language_info")
"""Notebook metadata kept; of ``language_info`` only the ``name``."""
AS_VERSION = 4
"""nbformat major version the notebooks are read and written as."""


def strip_notebook(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """A copy of a notebook without outputs, execution counts and run metadata.

    Parameters
    ----------
    nb : NotebookNode
        A notebook as read by :func:`nbformat.read` (version 4); not modified.

    Returns
    -------
    NotebookNode
        The copy: code cells with ``outputs = []`` and ``execution_count = None``, every cell's
        metadata empty, the notebook's metadata reduced to :data:`KEPT_NOTEBOOK_METADATA`.
    """
    out = copy.deepcopy(nb)
    for cell in out.cells:
        cell.metadata = nbformat.NotebookNode()
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    kept = nbformat.NotebookNode()
    for key in KEPT_NOTEBOOK_METADATA:
        if key in out.metadata:
            kept[key] = copy.deepcopy(out.metadata[key])
    if "language_info" in kept:
        kept["language_info"] = nbformat.NotebookNode(name=kept["language_info"].get("name", "python"))
    out.metadata = kept
    return out


def is_stripped(nb: nbformat.NotebookNode) -> bool:
    """Whether :func:`strip_notebook` would leave the notebook as it is.

    Parameters
    ----------
    nb : NotebookNode
        A notebook (version 4).

    Returns
    -------
    bool
        True when it has no outputs, no execution counts and no run metadata.
    """
    return strip_notebook(nb) == nb


def main(argv: Sequence[str] | None = None) -> int:
    """Strip the notebooks named on the command line (default: all in ``examples/``).

    Parameters
    ----------
    argv : sequence of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0, or 1 with ``--check`` when a notebook is not stripped.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("notebooks", nargs="*", type=Path, help="notebooks (default: examples/*.ipynb)")
    parser.add_argument("--check", action="store_true", help="only report notebooks that are not stripped")
    args = parser.parse_args(argv)
    paths = args.notebooks or sorted(EXAMPLES.glob("*.ipynb"))
    dirty = []
    for path in paths:
        nb = nbformat.read(path, as_version=AS_VERSION)
        if is_stripped(nb):
            continue
        dirty.append(path)
        if not args.check:
            stripped = strip_notebook(nb)
            nbformat.validate(stripped)
            nbformat.write(stripped, path)
    verb = "not stripped" if args.check else "stripped"
    for path in dirty:
        print(f"{verb}: {path}")
    return 1 if args.check and dirty else 0


if __name__ == "__main__":
    sys.exit(main())

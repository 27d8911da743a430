"""Every notebook in notebooks/ executes top to bottom (they are kept small for CI; the per-cell timeout only
catches a hung kernel: a loaded 2-core machine runs the personalisation notebook's training cell in > 300 s)."""

import pathlib

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((pathlib.Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path):
    nb = nbformat.read(path, as_version=4)
    root = str(path.parents[1])  # run from the repository root so the packages import
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": root}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors

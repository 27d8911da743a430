"""Execute a notebook top to bottom in a fresh kernel and return the error outputs (shared by the notebook tests)."""

import pathlib

import nbformat
from nbclient import NotebookClient

ROOT = pathlib.Path(__file__).parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def errors(path: pathlib.Path) -> list:
    """Run `path` from the repository root (so the packages import); the per-cell timeout only catches a hung
    kernel: a loaded 2-core machine runs the personalisation notebook's training cell in > 300 s."""
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]

"""The README's library example runs as written (it is read from README.md and executed in a scratch folder)."""

from __future__ import annotations

import pathlib
import re

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]


def library_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## The library", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the README's library section should hold one python block"
    return blocks[0]


def test_the_readme_library_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # it writes runs/example_decoder
    scope: dict = {}
    exec(compile(library_example(), "README.md (library example)", "exec"), scope)
    assert (tmp_path / "runs" / "example_decoder" / "manifest.json").is_file()
    angles = scope["angles"]
    assert angles.shape == (64, 5, 3) and np.isfinite(angles).all()
    # the exported decoder is the adapted one, and the adaptation and the meta-training moved the loss
    np.testing.assert_allclose(angles, np.asarray(scope["predict"](scope["adapted"], scope["ep"].query_x[0])),
                               rtol=1e-5, atol=1e-5)
    losses = np.asarray(scope["inner_losses"])
    assert losses[-1] < losses[0]
    assert float(scope["metrics"]["outer/query_loss"]) < 1.0

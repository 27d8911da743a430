"""Every notebook in notebooks/ executes top to bottom (they are kept small for CI).

A notebook that compiles the same programs as a test module runs at the end of that module instead, so the
JAX persistent compilation cache (`make test`) serves it what the module compiled: both run on one pytest
worker, in order (`--dist loadscope`).
"""

import pytest
from notebook_run import NOTEBOOKS, ROOT, errors

RUN_BESIDE = {"01_personalisation": "tests/test_personalize.py"}
HERE = [p for p in NOTEBOOKS if p.stem not in RUN_BESIDE]


@pytest.mark.parametrize("path", HERE, ids=[p.stem for p in HERE])
def test_notebook_executes(path):
    assert not errors(path)


def test_every_notebook_runs_somewhere():
    assert {p.stem for p in NOTEBOOKS} == {p.stem for p in HERE} | set(RUN_BESIDE)
    for stem, module in RUN_BESIDE.items():
        assert stem in (ROOT / module).read_text(), f"{module} does not run notebook {stem}"

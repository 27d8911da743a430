"""The layering contracts of pyproject.toml ([tool.importlinter], run by `make test` as `lint-imports`): they hold
on this tree, they fail on a forbidden import injected into a copy of it, and the bridge's list of forbidden
packages covers every dependency exolab installs but numpy and pyserial."""

from __future__ import annotations

import importlib.metadata
import pathlib
import shutil
import subprocess
import sys
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("mjx_models", "tasks", "learners", "bridge", "exolab")
LINT = pathlib.Path(sys.executable).with_name("lint-imports")
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _lint(cwd: pathlib.Path) -> subprocess.CompletedProcess:
    # lint-imports puts its working directory first on sys.path, so the copy's packages are the ones analysed
    return subprocess.run([str(LINT), "--no-cache", "--no-logo"], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> pathlib.Path:
    """A copy of the packages and pyproject.toml, without caches."""
    dst = tmp_path_factory.mktemp("layering")
    for p in PACKAGES:
        shutil.copytree(ROOT / p, dst / p, ignore=shutil.ignore_patterns("__pycache__", "*.xml"))
    shutil.copy(ROOT / "pyproject.toml", dst)
    return dst


def test_the_contracts_hold_on_the_copy(tree):
    r = _lint(tree)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "5 kept, 0 broken" in r.stdout


@pytest.mark.parametrize("module, line, broken", [
    ("learners/maml.py", "from tasks.taskset import TaskSet", "learners.maml -> tasks.taskset"),
    ("learners/ppo.py", "import mjx_models", "learners.ppo -> mjx_models"),
    ("mjx_models/exo3.py", "import tasks.signals", "mjx_models.exo3 -> tasks.signals"),
    ("tasks/gait.py", "from learners import gait_train", "tasks.gait -> learners.gait_train"),
    ("bridge/framing.py", "import jax", "bridge.framing -> jax"),
    ("bridge/loop.py", "import learners.export", "bridge.loop -> learners.export"),
    ("tasks/eeg.py", "import exolab.cli", "tasks.eeg -> exolab.cli"),
])
def test_a_forbidden_import_breaks_the_lint_step(tree, tmp_path, module, line, broken):
    bad = tmp_path / "tree"
    shutil.copytree(tree, bad)
    path = bad / module
    assert path.is_file(), module
    path.write_text(path.read_text() + f"\n{line}  # injected by the test\n")
    r = _lint(bad)
    assert r.returncode != 0, r.stdout
    assert broken in r.stdout, r.stdout


def test_the_bridge_contract_forbids_every_dependency_but_numpy_and_pyserial():
    contract = next(c for c in CONFIG["tool"]["importlinter"]["contracts"] if c["id"] == "bridge")
    forbidden = set(contract["forbidden_modules"])
    assert set(PACKAGES) - {"bridge"} <= forbidden
    top_level: dict[str, set[str]] = {}
    for module, dists in importlib.metadata.packages_distributions().items():
        for d in dists:
            top_level.setdefault(d.lower().replace("_", "-"), set()).add(module)
    for dep in CONFIG["project"]["dependencies"]:
        name = dep.split("==")[0].split("[")[0].strip().lower()
        modules = {m for m in top_level.get(name, ()) if not m.startswith("_")}
        assert modules, f"{name} is not installed"
        if name in ("numpy", "pyserial"):
            assert not modules & forbidden
        else:
            assert modules <= forbidden, f"add {sorted(modules - forbidden)} ({name}) to the bridge contract"

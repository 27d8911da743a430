"""Fault injection against the artefacts the bridge loads: an exported decoder or policy with a patched weight
or a mismatched pair of files, and damaged checkpoints."""

import json
import pathlib
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from learners import export
from learners.checkpoint import Checkpointer

W = np.arange(12, dtype=np.float32).reshape(4, 3) / 10


def _save(path, w=W):
    return export.save(path, lambda x: jnp.tanh(x @ w) * 28.0, np.zeros(4, np.float32), {"network": {"k": 1}})


def test_a_patched_weight_or_an_edited_manifest_is_refused(tmp_path):
    f = export.load(_save(tmp_path / "dec"))
    np.testing.assert_allclose(f(np.ones(4, np.float32)), 28.0 * np.tanh(np.ones(4) @ W), rtol=1e-6)
    prog = tmp_path / "dec" / "function.stablehlo"
    data = bytearray(prog.read_bytes())
    i = data.find(np.float32(1.1).tobytes())  # one weight, as the constant inside the program
    assert i > 0
    data[i + 3] ^= 0x10
    prog.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="does not match the digest"):  # before: loaded, wrong by orders
        export.load(tmp_path / "dec")
    _save(tmp_path / "dec")
    man = tmp_path / "dec" / "manifest.json"
    meta = json.loads(man.read_text())
    meta["input"]["shape"] = ["batch", 5]
    man.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not match the digest"):
        export.load(tmp_path / "dec")


def test_the_single_input_program_is_checked_and_an_artefact_without_it_still_loads(tmp_path):
    x = np.ones(4, np.float32)
    want = 28.0 * np.tanh(x @ W)
    f = export.load(_save(tmp_path / "dec"))
    assert f._single is not None
    np.testing.assert_allclose(f(x), want, rtol=1e-6)
    np.testing.assert_allclose(f(x[None])[0], want, rtol=1e-6)
    one = tmp_path / "dec" / "single.stablehlo"
    data = bytearray(one.read_bytes())
    data[data.find(np.float32(1.1).tobytes()) + 3] ^= 0x10
    one.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="single.stablehlo is missing or does not match"):
        export.load(tmp_path / "dec")
    one.unlink()
    with pytest.raises(ValueError, match="single.stablehlo is missing"):
        export.load(tmp_path / "dec")
    man = tmp_path / "dec" / "manifest.json"  # an artefact written before the single program existed
    meta = json.loads(man.read_text())
    del meta["single_digest"]
    man.write_text(json.dumps(meta))
    old = export.load(tmp_path / "dec")
    assert old._single is None
    np.testing.assert_allclose(old(x), want, rtol=1e-6)


def test_a_save_killed_between_its_files_leaves_the_old_artefact_or_a_refused_pair(tmp_path, monkeypatch):
    _save(tmp_path / "a")
    _save(tmp_path / "b", W * 2)
    (tmp_path / "a" / "function.stablehlo").write_bytes((tmp_path / "b" / "function.stablehlo").read_bytes())
    with pytest.raises(ValueError, match="mismatched"):  # before: the new program loaded with the old manifest
        export.load(tmp_path / "a")
    _save(tmp_path / "a")
    real = pathlib.Path.replace

    def killed(self, target):  # the process dies just before the new directory takes the old one's place
        if pathlib.Path(target).name == "a" and ".a." in self.name:
            raise KeyboardInterrupt
        return real(self, target)

    monkeypatch.setattr(pathlib.Path, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        _save(tmp_path / "a", W * 3)
    monkeypatch.undo()
    leftover = [p for p in tmp_path.iterdir() if p.name.startswith(".a.old.")]
    assert leftover and not (tmp_path / "a").exists()  # old artefact moved aside, none half-written in place
    assert export.load(leftover[0] / "a")(np.ones(4, np.float32)).shape == (3,)


@pytest.fixture
def two_steps(tmp_path):
    ck = Checkpointer(tmp_path / "ck", every=1)
    like = {"w": np.zeros(1000, np.float32), "b": np.zeros(3, np.float32)}
    for step in (1, 2):
        ck.save(step, {"w": np.arange(1000, dtype=np.float32) * step, "b": np.full(3, step, np.float32)},
                [{"epoch": step}], {"run": "r"})
    ck.close()
    return tmp_path / "ck", like


def _biggest(path: pathlib.Path) -> pathlib.Path:
    return max((p for p in path.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_with_a_warning(two_steps, damage):
    directory, like = two_steps
    f = _biggest(directory / "2" / "state")
    data = bytearray(f.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0x01  # one flipped byte (before: restored silently, or blocked the resume)
    else:
        data = data[: len(data) // 2]
    f.write_bytes(bytes(data))
    ck = Checkpointer(directory, every=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        epoch, state, history, description = ck.restore(like)
    ck.close()
    assert epoch == 1 and history == [{"epoch": 1}] and description == {"run": "r"}
    np.testing.assert_array_equal(state["w"], np.arange(1000, dtype=np.float32))
    assert any(str(directory / "2") in str(w.message) for w in caught)


def test_no_restorable_checkpoint_says_so(two_steps):
    directory, like = two_steps
    for step in ("1", "2"):
        f = _biggest(directory / step / "state")
        f.write_bytes(f.read_bytes()[:10])
    ck = Checkpointer(directory, every=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match=r"none of the checkpoints .* can be restored"):
            ck.restore(like)
    ck.close()

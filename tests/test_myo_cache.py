"""The on-disk dataset cache: a hit gives back what was simulated, anything the data depends on changes the entry,
a broken entry is simulated again, turning it off or an unwritable folder never stops a job."""

import shutil

import jax
import numpy as np
import pytest

from tasks import myo, myo_cache
from tasks.taskset import from_streams


def fake_dataset(seed=0):
    rng = np.random.default_rng(seed)
    streams = [[(rng.normal(size=(40, 21)).astype(np.float32), rng.normal(size=(40, 3)).astype(np.float32))
                for _ in range(2)] for _ in range(3)]
    ts = from_streams(streams, window=12, horizon=4, target_stride=2, task_names=("a", "b", "c"))
    return myo.MyoDataset(ts, np.array([0, 0, 1]), np.array([0, 1, 0]), np.array([False, True, False]),
                          users=[{"height_cm": 170.5, "seed": 3}])


@pytest.fixture
def simulator(monkeypatch):
    """Replaces the simulation with a fast fake and counts calls."""
    calls = []

    def make(config, key, progress=None):
        calls.append((config, np.asarray(jax.random.key_data(key)).tolist()))
        return fake_dataset(len(calls))

    monkeypatch.setattr(myo, "make_dataset", make)
    return calls


def assert_same(a, b):
    for f in ("signals", "targets", "lengths"):
        np.testing.assert_array_equal(getattr(a.tasks, f), getattr(b.tasks, f))
    assert (a.tasks.window, a.tasks.horizon, a.tasks.target_stride, a.tasks.task_names) == \
        (b.tasks.window, b.tasks.horizon, b.tasks.target_stride, b.tasks.task_names)
    for f in ("user", "movement", "loaded"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.users == b.users


def test_second_call_loads_what_the_first_simulated(tmp_path, simulator):
    cfg, key = myo.small_config(), jax.random.PRNGKey(0)
    said = []
    first = myo_cache.dataset(cfg, key, cache_dir=tmp_path, log=said.append)
    again = myo_cache.dataset(cfg, key, cache_dir=tmp_path, log=said.append)
    assert len(simulator) == 1 and "simulated and cached" in said[0] and "loaded from the cache" in said[1]
    assert_same(first, again)
    assert [p.suffix for p in tmp_path.iterdir()] == [".npys"], "no temporary file left behind"


def test_config_key_and_code_each_name_another_entry(tmp_path, monkeypatch):
    cfg, key = myo.small_config(), jax.random.PRNGKey(0)
    names = {myo_cache.entry_name(cfg, key), myo_cache.entry_name(myo.default_config(), key),
             myo_cache.entry_name(cfg, jax.random.PRNGKey(1))}
    assert len(names) == 3 and myo_cache.entry_name(cfg, key) == myo_cache.entry_name(cfg, key)
    root = myo_cache._ROOT
    for pkg in ("tasks", "mjx_models"):
        shutil.copytree(root / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(myo_cache, "_ROOT", tmp_path)
    before = myo_cache.entry_name(cfg, key)
    with open(tmp_path / "mjx_models" / "assets" / "exo3.xml", "a") as f:
        f.write("<!-- edited -->\n")
    assert myo_cache.entry_name(cfg, key) != before, "editing the exo3 model must not serve the old data"


@pytest.mark.parametrize("damage", ["foreign", "truncated"])
def test_a_broken_entry_is_simulated_again_and_replaced(tmp_path, simulator, damage):
    cfg, key = myo.small_config(), jax.random.PRNGKey(0)
    entry = tmp_path / myo_cache.entry_name(cfg, key)
    if damage == "foreign":
        entry.write_bytes(b"not an exolab entry")
    else:  # a copy cut short (the writer itself replaces atomically, so only a damaged disk or copy does this)
        myo_cache.dataset(cfg, key, cache_dir=tmp_path)
        entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
    said = []
    ds = myo_cache.dataset(cfg, key, cache_dir=tmp_path, log=said.append)
    calls = len(simulator)
    assert calls == (1 if damage == "foreign" else 2) and "unreadable" in said[0]
    assert_same(myo_cache.dataset(cfg, key, cache_dir=tmp_path), ds)
    assert len(simulator) == calls, "the replaced entry serves the next call"


def test_off_never_writes_and_an_unwritable_folder_still_gives_the_data(tmp_path, simulator, monkeypatch):
    monkeypatch.setenv("EXOLAB_CACHE_DIR", "off")
    assert myo_cache.default_dir() is None
    myo_cache.dataset(myo.small_config(), jax.random.PRNGKey(0))
    myo_cache.dataset(myo.small_config(), jax.random.PRNGKey(0))
    assert len(simulator) == 2
    monkeypatch.setenv("EXOLAB_CACHE_DIR", str(tmp_path / "c"))
    assert myo_cache.default_dir() == tmp_path / "c"
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder should be")
    said = []
    ds = myo_cache.dataset(myo.small_config(), jax.random.PRNGKey(0), cache_dir=blocker / "sub", log=said.append)
    assert ds.tasks.n_tasks == 3 and "could not cache" in said[0]


def test_only_the_most_recently_used_entries_are_kept(tmp_path, simulator):
    cfg = myo.small_config()
    for i in range(myo_cache.KEEP + 2):
        myo_cache.dataset(cfg, jax.random.PRNGKey(i), cache_dir=tmp_path)
    assert len(list(tmp_path.glob("myo-*.npys"))) == myo_cache.KEEP
    assert (tmp_path / myo_cache.entry_name(cfg, jax.random.PRNGKey(myo_cache.KEEP + 1))).is_file()
    assert not (tmp_path / myo_cache.entry_name(cfg, jax.random.PRNGKey(0))).exists()


def test_the_horizon_is_applied_on_load_and_names_no_other_entry(tmp_path, simulator):
    import dataclasses

    cfg, key = myo.small_config(), jax.random.PRNGKey(0)
    longer = dataclasses.replace(cfg, horizon_ms=200.0)
    assert myo_cache.entry_name(cfg, key) == myo_cache.entry_name(longer, key)
    a = myo_cache.dataset(cfg, key, cache_dir=tmp_path)
    b = myo_cache.dataset(longer, key, cache_dir=tmp_path)
    assert len(simulator) == 1 and (a.tasks.horizon, b.tasks.horizon) == (cfg.horizon, longer.horizon)
    assert b.tasks.target_stride == longer.target_stride

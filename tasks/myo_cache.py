"""On-disk cache of simulated myoelectric datasets, so a rerun, a resumed job or another job on the same data loads
the dataset in seconds instead of simulating it again (tracing and compiling the MJX rollouts is most of the
~40 s `tasks.myo.make_dataset` takes at either scale).

An entry is named by a hash of everything the data depends on: the `MyoConfig` (but its horizon, which only
says how windows are cut and is applied on load), the PRNG key, the source and
model files of `tasks` and `mjx_models`, and the numpy / scipy / jax / mujoco versions; editing the simulator
therefore never serves stale data. Entries are written atomically (a temporary file, then `os.replace`), a
corrupt or unreadable entry is simulated again, and only the `KEEP` most recently used entries are kept.

Where: `$EXOLAB_CACHE_DIR`, else `$XDG_CACHE_HOME/exolab`, else `~/.cache/exolab`; `EXOLAB_CACHE_DIR=off`
turns it off. Raw recordings (`keep_raw`) are never cached.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import os
import pathlib
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from tasks import myo
from tasks.taskset import TaskSet

KEEP = 4  # entries kept (the small dataset is ~0.2 GB, the study-scale one ~0.5 GB)
_ROOT = pathlib.Path(__file__).resolve().parents[1]
_PACKAGES = ("numpy", "scipy", "jax", "jaxlib", "mujoco", "mujoco-mjx", "myo-sim")


def default_dir() -> pathlib.Path | None:
    """The cache folder from the environment (see the module docstring); None when turned off."""
    env = os.environ.get("EXOLAB_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else pathlib.Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "exolab"


def entry_name(config: myo.MyoConfig, key) -> str:
    """`myo-<hash>.npys` for this configuration and key under the current code and package versions."""
    h = hashlib.sha256()
    fields = {k: v for k, v in dataclasses.asdict(config).items() if k not in _WINDOWING}
    h.update(json.dumps(fields, sort_keys=True, default=str).encode())
    h.update(np.asarray(jax.random.key_data(key)).tobytes())
    for pkg in ("tasks", "mjx_models"):
        for f in sorted((_ROOT / pkg).rglob("*")):
            if f.is_file() and f.suffix in (".py", ".xml"):
                h.update(str(f.relative_to(_ROOT)).encode())
                h.update(f.read_bytes())
    for pkg in _PACKAGES:
        try:
            h.update(f"{pkg}={importlib.metadata.version(pkg)}".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{pkg}=absent".encode())
    return f"myo-{h.hexdigest()[:20]}.npys"


_WINDOWING = ("horizon_ms", "n_targets")  # how windows are cut, not what is simulated: applied on load
_FIELDS = ("signals", "targets", "lengths", "user", "movement", "loaded")


def _save(ds: myo.MyoDataset, path: pathlib.Path) -> None:
    """One file of consecutive `.npy` records: the metadata as JSON text, then `_FIELDS` (not a zip: numpy reads
    an `.npz` member of this size ~10× slower than a plain file)."""
    ts = ds.tasks
    meta = {"window": ts.window, "horizon": ts.horizon, "target_stride": ts.target_stride,
            "task_names": list(ts.task_names), "users": ds.users}
    arrays = (ts.signals, ts.targets, ts.lengths, ds.user, ds.movement, ds.loaded)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, np.array(json.dumps(meta)))
            for a in arrays:
                np.save(f, np.asarray(a))
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def _records(path: pathlib.Path):
    """The file's `.npy` records, memory-mapped (reading ~0.2 GB into fresh memory takes seconds here, mapping it
    and copying it into XLA's buffer a fraction of one)."""
    with open(path, "rb") as f:
        while f.peek(1):
            version = np.lib.format.read_magic(f)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape, fortran, dtype = read_header(f)
            offset = f.tell()
            n = int(np.prod(shape)) * dtype.itemsize
            if dtype.hasobject or offset + n > path.stat().st_size:
                raise ValueError(f"{path} is truncated or not an exolab cache entry")
            yield np.memmap(path, dtype, "r", offset, shape, "F" if fortran else "C") if n else np.zeros(shape, dtype)
            f.seek(offset + n)


def _load(path: pathlib.Path) -> myo.MyoDataset:
    meta, *arrays = _records(path)
    meta, a = json.loads(str(np.asarray(meta))), dict(zip(_FIELDS, arrays, strict=True))
    ts = TaskSet(jnp.asarray(a["signals"]), jnp.asarray(a["targets"]), jnp.asarray(a["lengths"]),
                 meta["window"], meta["horizon"], meta["target_stride"], tuple(meta["task_names"]))
    return myo.MyoDataset(ts, *(np.array(a[k]) for k in ("user", "movement", "loaded")), meta["users"])


def _prune(folder: pathlib.Path, keep: int) -> None:
    """Keep the `keep` most recently used entries; drop temporary files a killed writer left over an hour ago."""
    entries = sorted(folder.glob("myo-*.npys"), key=lambda p: p.stat().st_mtime, reverse=True)
    stale = [p for p in folder.glob("myo-*.tmp") if time.time() - p.stat().st_mtime > 3600]
    for p in entries[keep:] + stale:
        p.unlink(missing_ok=True)


def dataset(config: myo.MyoConfig | None = None, key=None, progress=None,
            cache_dir: pathlib.Path | None | str = "default", log=None) -> myo.MyoDataset:
    """`tasks.myo.make_dataset(config, key)`, from the cache when this configuration and key were simulated before
    by the same code (`cache_dir=None`: always simulate). `log(str)` hears whether it was loaded or simulated."""
    config = config or myo.default_config()
    key = jax.random.PRNGKey(0) if key is None else key
    folder = default_dir() if cache_dir == "default" else cache_dir
    if folder is None:
        return myo.make_dataset(config, key, progress=progress)
    path = pathlib.Path(folder) / entry_name(config, key)
    if path.is_file():
        try:
            ds = _load(path)
            os.utime(path)
            if log:
                log(f"dataset: loaded from the cache {path} (EXOLAB_CACHE_DIR=off to simulate it again)")
            return _windowed(ds, config)
        except (OSError, ValueError, KeyError, EOFError) as e:  # a truncated or foreign file: simulate again
            if log:
                log(f"dataset: cache entry {path} unreadable ({e}); simulating again")
    ds = myo.make_dataset(config, key, progress=progress)
    try:
        _save(ds, path)
        _prune(path.parent, KEEP)
        if log:
            log(f"dataset: simulated and cached in {path}")
    except OSError as e:  # a full disk or read-only home must not stop the job
        if log:
            log(f"dataset: simulated; could not cache it in {path} ({e})")
    return _windowed(ds, config)


def _windowed(ds: myo.MyoDataset, config: myo.MyoConfig) -> myo.MyoDataset:
    """The dataset with the configuration's horizon (the one part of the configuration not in the entry's name)."""
    ds.tasks = ds.tasks.replace(horizon=config.horizon, target_stride=config.target_stride)
    return ds

"""Serialise a jitted decoder or policy with `jax.export`: StableHLO bytes plus a JSON manifest.

`save(path, fn, example, manifest)` writes `path` (a directory) holding
`function.stablehlo` (the serialised, batch-polymorphic export of
fn(x (B, ...)) -> y), `single.stablehlo` (fn on one unbatched input: what a
control loop calls, about twice as fast as the batched program at B = 1 for the
recurrent decoders) and `manifest.json` (shapes, dtypes, normalisation, rates,
network description, versions, and `digest` / `single_digest`: the SHA-256 of
each serialised program — which holds the weights — and of the input and output
shapes and dtypes). `load(path)` checks the digests and the programs' own input
shapes against the manifest (an artefact without `single.stablehlo` runs single
inputs through the batched program), and returns a callable on numpy arrays that needs jax
but neither flax nor optax. Both files are written into a temporary directory
that then replaces `path` as a whole, so a killed save leaves the previous
artefact or none, never a mismatched pair.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import shutil
import tempfile
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

MANIFEST_VERSION = 2  # 2: the manifest carries the digest


def atomic_write(path: pathlib.Path, data: bytes) -> None:
    """Write `data` to a temporary file beside `path`, then rename it over `path`."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def jsonable(x: Any) -> Any:
    """`x` with arrays and numpy scalars turned into lists and Python numbers."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray | jax.Array):
        return np.asarray(x).tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def save(path, fn: Callable, example: np.ndarray, manifest: dict | None = None) -> pathlib.Path:
    """Export fn(x (B, *example.shape)) -> y for any batch size B, with `manifest` merged into the JSON."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    example = np.asarray(example)
    (b,) = jax.export.symbolic_shape("batch")
    spec = jax.ShapeDtypeStruct((b, *example.shape), example.dtype)
    exp = jax.export.export(jax.jit(jax.vmap(fn)))(spec)
    single = bytes(jax.export.export(jax.jit(fn))(jax.ShapeDtypeStruct(example.shape, example.dtype)).serialize())
    out = jax.eval_shape(jax.vmap(fn), jax.ShapeDtypeStruct((1, *example.shape), example.dtype))
    meta = {
        "manifest_version": MANIFEST_VERSION,
        "input": {"shape": ["batch", *example.shape], "dtype": str(example.dtype)},
        "output": {"shape": ["batch", *out.shape[1:]], "dtype": str(out.dtype)},
        "versions": {"jax": jax.__version__, "exolab": _exolab_version()},
        **jsonable(manifest or {}),
    }
    program = bytes(exp.serialize())
    meta["digest"] = digest(program, meta)
    meta["single_digest"] = digest(single, meta)
    tmp = pathlib.Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    (tmp / "function.stablehlo").write_bytes(program)
    (tmp / "single.stablehlo").write_bytes(single)
    (tmp / "manifest.json").write_text(json.dumps(meta, indent=2) + "\n")
    old = None
    if path.exists():
        old = pathlib.Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.old."))
        path.replace(old / path.name)
    tmp.replace(path)
    if old is not None:
        shutil.rmtree(old)
    return path


def digest(program: bytes, manifest: dict) -> str:
    """SHA-256 of the serialised program (its weights included) and the manifest's input and output specs."""
    specs = json.dumps([manifest["input"], manifest["output"]], sort_keys=True).encode()
    return hashlib.sha256(program + specs).hexdigest()


def _exolab_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("exolab")
    except PackageNotFoundError:
        return "unknown"


class Exported:
    """A loaded export: call it on a numpy array (B, *input shape) or one unbatched input."""

    def __init__(self, path):
        path = pathlib.Path(path)
        for name in ("function.stablehlo", "manifest.json"):
            if not (path / name).is_file():
                raise FileNotFoundError(f"{path / name} is missing: {path} is not an exported function "
                                        f"(write one with learners.export.save)")
        self.manifest = json.loads((path / "manifest.json").read_text())
        if self.manifest.get("manifest_version") != MANIFEST_VERSION:
            raise ValueError(f"{path} has manifest version {self.manifest.get('manifest_version')}; this "
                             f"exolab reads version {MANIFEST_VERSION}: re-export it with this version")
        program = (path / "function.stablehlo").read_bytes()
        if self.manifest.get("digest") != digest(program, self.manifest):
            raise ValueError(f"{path}: function.stablehlo does not match the digest in manifest.json (a damaged, "
                             f"edited or mismatched artefact); re-export it")
        self._exp = jax.export.deserialize(bytearray(program))
        self.input_shape = tuple(self.manifest["input"]["shape"][1:])
        if tuple(self._exp.in_avals[0].shape[1:]) != self.input_shape:
            raise ValueError(f"{path}: the program takes {self._exp.in_avals[0].shape[1:]} but the manifest says "
                             f"{self.input_shape}; re-export it")
        self._batched = jax.jit(self._exp.call)  # jitted: the C++ dispatch path (an eager `call` costs ~0.5 ms)
        self._single = None
        if "single_digest" in self.manifest:
            one = (path / "single.stablehlo").read_bytes() if (path / "single.stablehlo").is_file() else b""
            if self.manifest["single_digest"] != digest(one, self.manifest):
                raise ValueError(f"{path}: single.stablehlo is missing or does not match the digest in "
                                 f"manifest.json (a damaged, edited or mismatched artefact); re-export it")
            exp1 = jax.export.deserialize(bytearray(one))
            if tuple(exp1.in_avals[0].shape) != self.input_shape:
                raise ValueError(f"{path}: single.stablehlo takes {exp1.in_avals[0].shape} but the manifest says "
                                 f"{self.input_shape}; re-export it")
            self._single = jax.jit(exp1.call)
        self.dtype = np.dtype(self.manifest["input"]["dtype"])

    def __call__(self, x) -> np.ndarray:
        x = np.asarray(x)
        if x.dtype != self.dtype:
            raise TypeError(f"input dtype {x.dtype} != exported {self.dtype}; cast with x.astype('{self.dtype}')")
        single = x.shape == self.input_shape
        if not single and x.shape[1:] != self.input_shape:
            raise ValueError(f"input shape {x.shape} matches neither {self.input_shape} nor "
                             f"(batch, {', '.join(map(str, self.input_shape))})")
        if single and self._single is not None:
            return np.asarray(self._single(x))
        y = np.asarray(self._batched(x[None] if single else x))
        return y[0] if single else y


def load(path) -> Exported:
    """The exported function at `path` as a numpy callable (see `Exported`)."""
    return Exported(path)

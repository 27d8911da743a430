"""Append-only, crash-safe loop log: one JSON object per line, and every raw sample beside it; both flushed and
fsync'ed by `commit()`.

The loop appends each tick's record (angles, reference, command, safety) with `write(record)` and the raw
samples that arrived in the tick with `samples(tick, {"encoders": (n, 5), "emg": (n, 16), ...})` — float32
blocks in `<log>.samples` (tick u32, block count u8; per block: name length u8, name, rows u32, columns u16,
rows × columns little-endian float32). It calls `commit()` before it acknowledges anything (sends the command
the records describe), so a killed process loses nothing it already acted on; at worst the last,
unacknowledged line or block is cut short, and `read()` / `read_samples()` skip a truncated tail. A log is
never rewritten: reopening appends.
"""

from __future__ import annotations

import json
import os
import pathlib
import struct

import numpy as np


def _plain(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"cannot log {type(x).__name__}")


class LoopLog:
    def __init__(self, path):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=0)  # noqa: SIM115 - held open for the loop's life
        self._pending = bytearray()
        self._samples_f = None
        self._samples = bytearray()

    def write(self, record: dict) -> None:
        self._pending += (json.dumps(record, default=_plain, separators=(",", ":")) + "\n").encode()

    def samples(self, tick: int, blocks: dict[str, np.ndarray]) -> None:
        """Queue the raw samples (rows, columns) of one tick for the samples file (written by `commit`)."""
        blocks = {k: np.asarray(v, "<f4").reshape(len(v), -1) for k, v in blocks.items() if len(v)}
        if not blocks:
            return
        self._samples += struct.pack("<IB", tick, len(blocks))
        for name, x in blocks.items():
            key = name.encode()
            self._samples += struct.pack("<B", len(key)) + key + struct.pack("<IH", *x.shape) + x.tobytes()

    def commit(self) -> None:
        if self._samples:  # the samples first: a record never refers to samples that are not on disk
            if self._samples_f is None:
                self._samples_f = open(samples_path(self.path), "ab", buffering=0)  # noqa: SIM115
            self._samples_f.write(self._samples)
            self._samples.clear()
            os.fsync(self._samples_f.fileno())
        if self._pending:
            self._f.write(self._pending)
            self._pending.clear()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self.commit()
        self._f.close()
        if self._samples_f is not None:
            self._samples_f.close()


def samples_path(path) -> pathlib.Path:
    path = pathlib.Path(path)
    return path.with_name(path.stem + ".samples")


def read_samples(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{name: (tick of each row (N,), rows (N, columns))} from the samples beside the log at `path`; a block
    cut short by a crash is skipped."""
    data = samples_path(path).read_bytes() if samples_path(path).exists() else b""
    ticks: dict[str, list] = {}
    rows: dict[str, list] = {}
    i = 0
    try:
        while i < len(data):
            tick, n = struct.unpack_from("<IB", data, i)
            i += 5
            for _ in range(n):
                (k,) = struct.unpack_from("<B", data, i)
                name = data[i + 1:i + 1 + k].decode()
                r, c = struct.unpack_from("<IH", data, i + 1 + k)
                i += 1 + k + 6
                if i + 4 * r * c > len(data):
                    raise struct.error("truncated block")
                rows.setdefault(name, []).append(np.frombuffer(data, "<f4", r * c, i).reshape(r, c))
                ticks.setdefault(name, []).append(np.full(r, tick))
                i += 4 * r * c
    except struct.error:
        pass  # the unterminated tail of a killed loop
    return {k: (np.concatenate(ticks[k]), np.concatenate(rows[k])) for k in rows}


def read(path) -> list[dict]:
    """Every complete record; a truncated last line (a crash mid-write) is skipped."""
    out = []
    data = pathlib.Path(path).read_bytes()
    lines = data.split(b"\n")
    for i, line in enumerate(lines):
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # the unterminated tail
                break
            raise ValueError(f"{path}: line {i + 1} is corrupt (not a crash tail); the log was edited") from None
    return out

"""Append-only, crash-safe loop log: one JSON object per line, flushed and fsync'ed by `commit()`.

The loop appends every sample and command with `write(record)` and calls `commit()` before it acknowledges
anything (sends the command the records describe), so a killed process loses nothing it already acted on;
at worst the last, unacknowledged line is cut short, and `read()` skips a truncated final line. A log is
never rewritten: reopening appends.
"""

from __future__ import annotations

import json
import os
import pathlib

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

    def write(self, record: dict) -> None:
        self._pending += (json.dumps(record, default=_plain, separators=(",", ":")) + "\n").encode()

    def commit(self) -> None:
        if self._pending:
            self._f.write(self._pending)
            self._pending.clear()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self.commit()
        self._f.close()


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

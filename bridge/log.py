"""Append-only, crash-safe loop log: one JSON object per line, and every raw sample beside it, written to disk by
a flusher thread so that the control tick never waits on the disk.

The loop appends each tick's record (angles, reference, command, safety) with `write(record)` and the raw
samples that arrived in the tick with `samples(tick, {"encoders": (n, 5), "emg": (n, 16), ...})` — float32
blocks in `<log>.samples` (tick u32, block count u8; per block: name length u8, name, rows u32, columns u16,
rows × columns little-endian float32). Both only append to memory. A thread writes and fsyncs what has
accumulated every `flush_interval_s` (samples first: a record never refers to samples that are not on disk),
so a killed process loses at most the last `flush_interval_s` of records and samples; `flush()` does the same
at once and `close()` flushes and marks the log closed.

A disk that fails (full, removed) does not block the writer either: the flusher keeps the unwritten data,
retries, and `check()` raises `LogFailed` with the cause, which the loop turns into a safe stop.

Reopening appends. A log whose last session was killed ends in a partial line or block: the reopen truncates
that tail and appends `{"event": "reopened", ...}` saying how many bytes were cut and whether the previous
session closed the log (if not, up to its flush interval of records is missing). `rotate(path)` moves a log and
its samples aside together (`<stem>.prev.jsonl` / `<stem>.prev.samples`) so a rerun starts both afresh.
"""

from __future__ import annotations

import json
import os
import pathlib
import struct
import threading
import time

import numpy as np

FLUSH_INTERVAL_S = 0.02
CLOSED = {"event": "closed"}


class LogFailed(OSError):
    pass


def _plain(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"cannot log {type(x).__name__}")


class LoopLog:
    def __init__(self, path, flush_interval_s: float = FLUSH_INTERVAL_S):
        if not 0 < flush_interval_s <= 1.0:
            raise ValueError(f"flush_interval_s must be in (0, 1] s, got {flush_interval_s}")
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_interval_s = flush_interval_s
        cut, closed = _cut_records(self.path), None
        cut_samples = _cut_samples(samples_path(self.path))
        if self.path.stat().st_size if self.path.exists() else 0:
            last = _last_record(self.path)
            closed = last == CLOSED
        self._f = open(self.path, "ab", buffering=0)  # noqa: SIM115 - held open for the loop's life
        self._samples_f = open(samples_path(self.path), "ab", buffering=0)  # noqa: SIM115
        self._pending, self._samples = bytearray(), bytearray()
        self._lock = threading.Lock()  # guards the two buffers
        self._disk = threading.Lock()  # one writer at a time (the flusher, `flush`, `close`)
        self.error: BaseException | None = None
        self._closed = threading.Event()
        if closed is not None:
            self.write({"t": time.monotonic(), "event": "reopened", "cut_bytes": cut, "cut_sample_bytes": cut_samples,
                        "previous_closed": closed})
        self._thread = threading.Thread(target=self._flusher, daemon=True, name=f"log flusher {self.path.name}")
        self._thread.start()

    def write(self, record: dict) -> None:
        line = (json.dumps(record, default=_plain, separators=(",", ":")) + "\n").encode()
        with self._lock:
            self._pending += line

    def samples(self, tick: int, blocks: dict[str, np.ndarray]) -> None:
        """Queue the raw samples (rows, columns) of one tick for the samples file."""
        blocks = {k: np.asarray(v, "<f4").reshape(len(v), -1) for k, v in blocks.items() if len(v)}
        if not blocks:
            return
        out = bytearray(struct.pack("<IB", tick, len(blocks)))
        for name, x in blocks.items():
            key = name.encode()
            out += struct.pack("<B", len(key)) + key + struct.pack("<IH", *x.shape) + x.tobytes()
        with self._lock:
            self._samples += out

    def check(self) -> None:
        """Raise `LogFailed` if the disk refused what the flusher wrote (the data is still held)."""
        if self.error is not None:
            raise LogFailed(f"{self.path}: the log cannot be written ({self.error}); nothing more is recorded") \
                from self.error

    def flush(self) -> None:
        """Write and fsync everything queued so far (blocking; the loop itself never calls it)."""
        with self._disk:
            with self._lock:
                samples, pending = bytes(self._samples), bytes(self._pending)
                self._samples.clear()
                self._pending.clear()
            left = {"samples": samples, "records": pending}
            try:
                for key, f in (("samples", self._samples_f), ("records", self._f)):
                    if left[key]:
                        while left[key]:
                            left[key] = left[key][f.write(left[key]):]
                        os.fsync(f.fileno())
                self.error = None
            except OSError as e:
                with self._lock:  # kept for the next try: what was queued is not dropped
                    self._samples[:0], self._pending[:0] = left["samples"], left["records"]
                self.error = e
                raise

    def _flusher(self) -> None:
        while not self._closed.wait(self.flush_interval_s):
            try:
                self.flush()
            except (OSError, ValueError):  # ValueError: the file was closed under us
                pass

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self._thread.join()
        self.write(CLOSED)
        try:
            self.flush()
        finally:
            self._f.close()
            self._samples_f.close()


def samples_path(path) -> pathlib.Path:
    path = pathlib.Path(path)
    return path.with_name(path.stem + ".samples")


def rotate(path) -> None:
    """Move the log at `path` and its samples to `<stem>.prev.*` together (replacing an older generation)."""
    path = pathlib.Path(path)
    prev = path.with_name(path.stem + ".prev" + path.suffix)
    for src, dst in ((path, prev), (samples_path(path), samples_path(prev))):
        if src.exists():
            src.replace(dst)
        elif dst.exists():
            dst.unlink()  # the older generation's samples must not pair with the newer records


def _cut_records(path: pathlib.Path) -> int:
    """Truncate a partial last line (a crash mid-write); returns the bytes cut."""
    if not path.exists():
        return 0
    data = path.read_bytes()
    keep = data.rfind(b"\n") + 1
    if keep < len(data):
        os.truncate(path, keep)
    return len(data) - keep


def _last_record(path: pathlib.Path):
    lines = path.read_bytes().rstrip(b"\n").rsplit(b"\n", 1)
    try:
        return json.loads(lines[-1])
    except json.JSONDecodeError:
        return None


def _blocks(data: bytes):
    """Yield (end offset, tick, name, rows) of each complete block; stops at a truncated tail."""
    i = 0
    try:
        while i < len(data):
            tick, n = struct.unpack_from("<IB", data, i)
            j, blocks = i + 5, []
            for _ in range(n):
                (k,) = struct.unpack_from("<B", data, j)
                name = data[j + 1:j + 1 + k].decode()
                r, c = struct.unpack_from("<IH", data, j + 1 + k)
                j += 1 + k + 6
                if j + 4 * r * c > len(data):
                    return
                blocks.append((name, np.frombuffer(data, "<f4", r * c, j).reshape(r, c)))
                j += 4 * r * c
            i = j
            for name, x in blocks:
                yield i, tick, name, x
    except (struct.error, UnicodeDecodeError):
        return


def _cut_samples(path: pathlib.Path) -> int:
    if not path.exists():
        return 0
    data = path.read_bytes()
    keep = max((end for end, *_ in _blocks(data)), default=0)
    if keep < len(data):
        os.truncate(path, keep)
    return len(data) - keep


def read_samples(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{name: (tick of each row (N,), rows (N, columns))} from the samples beside the log at `path`; a block
    cut short by a crash is skipped."""
    data = samples_path(path).read_bytes() if samples_path(path).exists() else b""
    ticks: dict[str, list] = {}
    rows: dict[str, list] = {}
    for _, tick, name, x in _blocks(data):
        rows.setdefault(name, []).append(x)
        ticks.setdefault(name, []).append(np.full(len(x), tick))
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

"""The wearable stimulator's parent → child-node link: TENS on/off commands over TCP on loopback.

Class stream → schedule: class 0 → node 1 (left leg) stimulates, class 1 → node 2 (right leg), -1 (no
decision) → both off. An active node delivers a 50 Hz pulse train (`schedule` gives the pulse times).

Message (22 bytes, little-endian; `struct` format "<4sIBBHHd"):
    magic     4 bytes  b"TENS"
    seq       uint32   message counter from 0 (per parent)
    node      uint8    1 or 2
    on        uint8    1 = stimulate, 0 = off
    freq_hz   uint16   pulse rate while on (50)
    pulse_us  uint16   pulse width (µs)
    stamp     float64  seconds since the parent started
The parent sends a message when a node's state changes and a keep-alive (the same state again) at least
every `keepalive_s`; a child node that has received no valid message for `timeout_s` (bytes that do not make
one do not count), or whose link delivers a corrupt message, switches itself off (the safe state). A command
whose frequency or pulse width is outside the device's range (`FREQ_RANGE_HZ`, `PULSE_RANGE_US`) is corrupt:
`Command` refuses to pack it and the child node to act on it.

`ChildNode(port=0)` is a simulated child node (a TCP server thread that logs what it receives and when);
`Parent(ports)` connects to the nodes and `update(cls)` turns a decision into commands.
"""

from __future__ import annotations

import dataclasses
import socket
import struct
import threading
import time

import numpy as np

FORMAT = "<4sIBBHHd"
SIZE = struct.calcsize(FORMAT)
MAGIC = b"TENS"
FREQ_HZ = 50
PULSE_US = 200
FREQ_RANGE_HZ = (1, 150)  # the simulated TENS device's range, as common TENS units
PULSE_RANGE_US = (20, 400)


def _check_range(freq_hz, pulse_us) -> None:
    if not (FREQ_RANGE_HZ[0] <= freq_hz <= FREQ_RANGE_HZ[1] and PULSE_RANGE_US[0] <= pulse_us <= PULSE_RANGE_US[1]):
        raise ValueError(f"stimulation at {freq_hz} Hz, {pulse_us} µs is outside the device's range "
                         f"({FREQ_RANGE_HZ[0]}–{FREQ_RANGE_HZ[1]} Hz, {PULSE_RANGE_US[0]}–{PULSE_RANGE_US[1]} µs)")


@dataclasses.dataclass(frozen=True)
class Command:
    node: int
    on: bool
    seq: int = 0
    stamp: float = 0.0
    freq_hz: int = FREQ_HZ
    pulse_us: int = PULSE_US

    def pack(self) -> bytes:
        _check_range(self.freq_hz, self.pulse_us)
        return struct.pack(FORMAT, MAGIC, self.seq, self.node, int(self.on), self.freq_hz, self.pulse_us, self.stamp)

    @staticmethod
    def unpack(data: bytes) -> Command:
        if len(data) != SIZE:
            raise ValueError(f"a TENS command is {SIZE} bytes, got {len(data)}")
        magic, seq, node, on, freq, pulse, stamp = struct.unpack(FORMAT, data)
        if magic != MAGIC or node not in (1, 2) or on not in (0, 1):
            raise ValueError(f"corrupt TENS command (magic {magic!r}, node {node}, on {on})")
        _check_range(freq, pulse)
        return Command(node, bool(on), seq, stamp, freq, pulse)


def node_states(pred: np.ndarray) -> np.ndarray:
    """(T,) classes (-1 = none) → (T, 2) bool: whether node 1 / node 2 stimulates."""
    pred = np.asarray(pred)
    return np.stack([pred == 0, pred == 1], axis=1)


def schedule(pred: np.ndarray, fs: float, freq_hz: float = FREQ_HZ) -> list[np.ndarray]:
    """Pulse times (s) for node 1 and node 2: a train at `freq_hz` from each activation while it lasts."""
    active = node_states(pred)
    out = []
    for n in range(2):
        a = np.r_[False, active[:, n], False].astype(np.int8)
        starts, ends = np.flatnonzero(np.diff(a) == 1), np.flatnonzero(np.diff(a) == -1)
        counts = [int(np.ceil((e - s) * freq_hz / fs - 1e-9)) for s, e in zip(starts, ends, strict=True)]
        trains = [s / fs + np.arange(c) / freq_hz for s, c in zip(starts, counts, strict=True)]
        out.append(np.concatenate(trains) if trains else np.zeros(0))
    return out


class ChildNode:
    """A simulated child node on 127.0.0.1:port (0 = any free port; see `.port`). `log` holds
    (receive time, Command or "timeout"/"corrupt"/"closed"); `on` is the node's current output state."""

    def __init__(self, port: int = 0, timeout_s: float = 0.5):
        if not 0 < timeout_s < float("inf"):
            raise ValueError(f"timeout_s must be positive and finite, got {timeout_s}")
        self._server = socket.create_server(("127.0.0.1", port))
        self.port = self._server.getsockname()[1]
        self.timeout_s = timeout_s
        self.on = False
        self.log: list[tuple[float, object]] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _safe(self, why: str):
        with self._lock:
            self.on = False
            self.log.append((time.monotonic(), why))

    def _serve(self):
        try:
            conn, _ = self._server.accept()
        except OSError:
            return
        conn.settimeout(min(0.01, self.timeout_s / 4))  # how often the silence is checked
        buf, last_valid = b"", time.monotonic()
        while True:
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                chunk = None
            except OSError:
                chunk = b""
            if chunk == b"":
                self._safe("closed")
                conn.close()
                return
            buf += chunk or b""
            while len(buf) >= SIZE:
                try:
                    cmd = Command.unpack(buf[:SIZE])
                except ValueError:
                    self._safe("corrupt")
                    buf = buf[1:]  # resynchronise on the next magic
                    start = buf.find(MAGIC)
                    buf = buf[start:] if start >= 0 else b""
                    continue
                buf = buf[SIZE:]
                last_valid = time.monotonic()
                with self._lock:
                    self.on = cmd.on
                    self.log.append((last_valid, cmd))
            if self.on and time.monotonic() - last_valid > self.timeout_s:
                self._safe("timeout")

    def commands(self) -> list[Command]:
        with self._lock:
            return [c for _, c in self.log if isinstance(c, Command)]

    def close(self):
        self._server.close()


class Parent:
    """Connects to the two child nodes and turns decisions into commands."""

    def __init__(self, ports: tuple[int, int], keepalive_s: float = 0.1, pulse_us: int = PULSE_US):
        _check_range(FREQ_HZ, pulse_us)
        if not keepalive_s > 0:  # inf: no keep-alives (the node then switches off after its timeout)
            raise ValueError(f"keepalive_s must be > 0, got {keepalive_s}")
        self._socks = [socket.create_connection(("127.0.0.1", p), timeout=2.0) for p in ports]
        for s in self._socks:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.keepalive_s, self.pulse_us = keepalive_s, pulse_us
        self.state = [False, False]
        self._last_sent = [-np.inf, -np.inf]
        self._seq = 0
        self._t0 = time.monotonic()

    def _send(self, node: int, on: bool):
        cmd = Command(node, on, self._seq, time.monotonic() - self._t0, FREQ_HZ, self.pulse_us)
        self._socks[node - 1].sendall(cmd.pack())
        self._seq += 1
        self._last_sent[node - 1] = time.monotonic()

    def update(self, cls: int) -> None:
        """Apply one decision (0, 1, or -1 = none): send changes, and keep-alives when due."""
        want = [cls == 0, cls == 1]
        now = time.monotonic()
        for n in range(2):
            if want[n] != self.state[n] or now - self._last_sent[n] >= self.keepalive_s:
                self._send(n + 1, want[n])
                self.state[n] = want[n]

    def close(self) -> None:
        for n in (1, 2):
            try:
                self._send(n, False)
            except OSError:
                pass
        for s in self._socks:
            s.close()

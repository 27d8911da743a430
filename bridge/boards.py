"""Framed serial links to the exoskeleton's two boards (pyserial, 115200 baud), and simulated boards.

Payloads (inside `bridge.framing` frames):
    b"P" + "<3f"   host → actuator board: pressure command per line (psi)
    b"K" + "<B"    actuator board → host: acknowledges the command frame with that sequence number
    b"E" + "<3iI"  encoder board → host: quadrature counts of the 3 joints, board clock (µs)
`COUNTS_PER_REV` converts counts to degrees (a 2048-line encoder read in quadrature).

`BoardLink(port)` opens a serial port (a device path, or any pyserial URL) and sends/receives frames; neither
blocks: `send` writes what the port takes now and keeps the rest for the next call, and a board that leaves
more than `TX_BACKLOG` bytes unread raises `LinkLost`, as does a port that goes away (the board is unplugged).
`SimulatedBoard` is the device side for tests and demos: it holds the master end of a pty pair (the host
opens `.port`, the slave) and runs a thread that answers like the Arduino firmware would — the actuator board
acknowledges and applies pressure commands and vents (zero pressure) when no valid command has arrived for
`command_timeout_s` (the firmware's own fallback, default `COMMAND_TIMEOUT_S`); the encoder board streams counts
from `angles_fn()` at `rate_hz`. `.applied` lists (time, pressure) of every change of the actuator's output,
`.last_command_at` the time of its last applied command (the start of the firmware's timeout), `.passes` the
times of its thread's last 4096 passes (each reads what has arrived, then acts: a gap shows a starved thread).
Faults to exercise the host: `inject(raw_bytes)` (garbage), `drop_next(n)` (frames lost), `stall()` (stops
sending and acting on commands), `cut_return()` (the board → host line is lost: the board goes on reading and
applying commands, but nothing it sends reaches the host, so an actuator's acknowledgements stop while its
output follows the host), `hang()` (the firmware freezes: reads nothing, so the host's writes pile up),
`unplug()` (closes the pty).
"""

from __future__ import annotations

import collections
import os
import struct
import threading
import time
from collections.abc import Callable

import numpy as np
import serial

from bridge import framing

BAUD = 115200
COUNTS_PER_REV = 2048 * 4
COMMAND_TIMEOUT_S = 0.1  # the actuator firmware vents after this long without a valid command
TX_BACKLOG = 256  # bytes a link may hold unsent (~14 pressure frames) before the board counts as gone


class LinkLost(ConnectionError):
    pass


class AckLost(LinkLost):
    """The actuator board stopped acknowledging commands."""


def pressure_payload(psi) -> bytes:
    return b"P" + struct.pack("<3f", *np.asarray(psi, np.float64).reshape(3))


def encoder_payload(counts, micros: int) -> bytes:
    return b"E" + struct.pack("<3iI", *(int(c) for c in counts), int(micros) & 0xFFFFFFFF)


def counts_to_deg(counts) -> np.ndarray:
    return np.asarray(counts, np.float64) * 360.0 / COUNTS_PER_REV


def deg_to_counts(deg) -> np.ndarray:
    return np.round(np.asarray(deg, np.float64) * COUNTS_PER_REV / 360.0).astype(np.int64)


def parse(payload: bytes) -> tuple[str, tuple]:
    """→ (kind, values): ("pressure", psi (3,)), ("ack", (seq,)), ("encoders", (counts (3,), micros))."""
    kind, body = payload[:1], payload[1:]
    try:
        if kind == b"P":
            return "pressure", (np.array(struct.unpack("<3f", body)),)
        if kind == b"K":
            return "ack", struct.unpack("<B", body)
        if kind == b"E":
            *counts, micros = struct.unpack("<3iI", body)
            return "encoders", (np.array(counts), micros)
    except struct.error as e:
        raise ValueError(f"payload {payload!r} has the wrong length for its kind") from e
    raise ValueError(f"unknown payload kind {kind!r}")


class BoardLink:
    def __init__(self, port: str, baud: int = BAUD):
        try:
            self._ser = serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=0)
        except (serial.SerialException, ValueError) as e:
            raise LinkLost(f"cannot open {port} at {baud} baud: {e}; check the board is plugged in and that "
                           f"no other program holds the port") from e
        self.port = port
        self.decoder = framing.Decoder()
        self._seq = 0
        self._tx = bytearray()

    def send(self, payload: bytes, urgent: bool = False) -> int:
        """Queue one frame and write what the port takes now; returns its sequence number. `urgent` drops what
        is still queued first (the board resynchronises on the next start byte)."""
        seq = self._seq
        if urgent:
            self._tx.clear()
        self._tx += framing.encode(seq, payload)
        self._seq = (self._seq + 1) % 256
        try:
            fd = getattr(self._ser, "fd", None)  # a posix port: write without pyserial's retry loop
            n = os.write(fd, self._tx) if fd is not None else self._ser.write(self._tx)
        except BlockingIOError:
            n = 0
        except (serial.SerialException, OSError) as e:
            raise LinkLost(f"{self.port}: write failed ({e}); the board is gone") from e
        del self._tx[:n or 0]
        if len(self._tx) > TX_BACKLOG:
            raise LinkLost(f"{self.port}: the board has left {len(self._tx)} bytes unread; it stopped reading")
        return seq

    def receive(self) -> list[framing.Frame]:
        try:
            data = self._ser.read(max(1, self._ser.in_waiting))  # timeout 0: b"" when nothing waits
        except (serial.SerialException, OSError) as e:
            raise LinkLost(f"{self.port}: read failed ({e}); the board is gone") from e
        return self.decoder.feed(data) if data else []

    def close(self) -> None:
        self._ser.close()


class SimulatedBoard:
    """kind "actuator" (acknowledges pressure commands; `.pressure` is the last applied) or "encoder"
    (streams `angles_fn()` degrees as counts at `rate_hz`)."""

    def __init__(self, kind: str, angles_fn: Callable[[], np.ndarray] | None = None, rate_hz: float = 500.0,
                 command_timeout_s: float = COMMAND_TIMEOUT_S):
        if kind not in ("actuator", "encoder"):
            raise ValueError(f"kind must be 'actuator' or 'encoder', got {kind!r}")
        if kind == "encoder" and angles_fn is None:
            raise ValueError("an encoder board needs angles_fn")
        if not 0 < command_timeout_s < float("inf") or not 0 < rate_hz < float("inf"):
            raise ValueError(f"command_timeout_s and rate_hz must be positive and finite, got {command_timeout_s}, "
                             f"{rate_hz}")
        import tty

        self.kind, self.angles_fn, self.rate_hz = kind, angles_fn, rate_hz
        self.command_timeout_s = command_timeout_s
        self._master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        self._slave = slave
        self.pressure = np.zeros(3)
        self.applied: list[tuple[float, np.ndarray]] = []
        self.vents = 0  # times the firmware's command timeout vented
        self.last_command_at: float | None = None
        self.passes: collections.deque[float] = collections.deque(maxlen=4096)
        self.received: list[framing.Frame] = []
        self._drop, self._stalled, self._hung, self._alive = 0, False, False, True
        self._return_cut = False
        self.cut_frames = 0  # frames the board sent into a cut return line (`cut_return`)
        self.overflows = 0  # frames lost because the host was not reading (the pty buffer was full)
        self._seq = 0
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        threading.Thread(target=self._run, daemon=True).start()

    def _write(self, payload: bytes) -> None:
        frame = framing.encode(self._seq, payload)
        self._seq = (self._seq + 1) % 256
        with self._lock:
            if self._return_cut:
                self.cut_frames += 1
                return
            if self._drop:
                self._drop -= 1
                return
        try:
            os.write(self._master, frame)
        except BlockingIOError:  # nobody reading: a UART without flow control loses the frame, as here
            self.overflows += 1

    def _apply(self, p: np.ndarray, now: float) -> None:
        if not np.array_equal(p, self.pressure):
            self.applied.append((now, p))
        self.pressure = p

    def _run(self) -> None:
        dec = framing.Decoder()
        period = 1.0 / self.rate_hz
        next_t = last_cmd = time.monotonic()
        os.set_blocking(self._master, False)
        while self._alive:
            if self._hung:
                time.sleep(0.001)
                continue
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                data = b""
            except OSError:
                return
            now = time.monotonic()
            self.passes.append(now)
            for f in dec.feed(data):
                self.received.append(f)
                if self.kind == "actuator" and not self._stalled:
                    try:
                        kind, (p,) = parse(f.payload)
                    except ValueError:
                        continue
                    if kind == "pressure":
                        self._apply(p, now)
                        last_cmd = self.last_command_at = now
                        self._write(b"K" + struct.pack("<B", f.seq))
            if self.kind == "actuator" and now - last_cmd > self.command_timeout_s and np.any(self.pressure):
                self._apply(np.zeros(3), now)
                self.vents += 1
            if self.kind == "encoder" and not self._stalled and now >= next_t:
                self._write(encoder_payload(deg_to_counts(self.angles_fn()), (now - self._t0) * 1e6))
                next_t += period
            time.sleep(0.0005)

    def inject(self, raw: bytes) -> None:
        os.write(self._master, raw)

    def drop_next(self, n: int) -> None:
        with self._lock:
            self._drop += n

    def stall(self, stalled: bool = True) -> None:
        self._stalled = stalled

    def cut_return(self, cut: bool = True) -> None:
        """Lose the board → host line (a broken TX wire): commands are still read and applied, nothing sent
        back arrives."""
        with self._lock:
            self._return_cut = cut

    def hang(self, hung: bool = True) -> None:
        self._hung = hung

    def unplug(self) -> None:
        self._alive = False
        time.sleep(0.01)
        os.close(self._master)
        os.close(self._slave)

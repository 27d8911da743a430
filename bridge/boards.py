"""Framed serial links to the exoskeleton's two boards (pyserial, 115200 baud), and simulated boards.

Payloads (inside `bridge.framing` frames):
    b"P" + "<3f"   host → actuator board: pressure command per line (psi)
    b"K" + "<B"    actuator board → host: acknowledges the command frame with that sequence number
    b"E" + "<3iI"  encoder board → host: quadrature counts of the 3 joints, board clock (µs)
`COUNTS_PER_REV` converts counts to degrees (a 2048-line encoder read in quadrature).

`BoardLink(port)` opens a serial port (a device path, or any pyserial URL) and sends/receives frames;
`receive()` is non-blocking and raises `LinkLost` when the port goes away (the board is unplugged).
`SimulatedBoard` is the device side for tests and demos: it holds the master end of a pty pair (the host
opens `.port`, the slave) and runs a thread that answers like the Arduino firmware would — the actuator board
acknowledges and applies pressure commands, the encoder board streams counts from `angles_fn()` at `rate_hz`.
Faults to exercise the host: `inject(raw_bytes)` (garbage), `drop_next(n)` (frames lost), `stall()` (stops
sending), `unplug()` (closes the pty).
"""

from __future__ import annotations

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


class LinkLost(ConnectionError):
    pass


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
            self._ser = serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=0.5)
        except (serial.SerialException, ValueError) as e:
            raise LinkLost(f"cannot open {port} at {baud} baud: {e}; check the board is plugged in and that "
                           f"no other program holds the port") from e
        self.port = port
        self.decoder = framing.Decoder()
        self._seq = 0

    def send(self, payload: bytes) -> int:
        seq = self._seq
        try:
            self._ser.write(framing.encode(seq, payload))
        except (serial.SerialException, OSError) as e:
            raise LinkLost(f"{self.port}: write failed ({e}); the board is gone") from e
        self._seq = (self._seq + 1) % 256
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

    def __init__(self, kind: str, angles_fn: Callable[[], np.ndarray] | None = None, rate_hz: float = 500.0):
        if kind not in ("actuator", "encoder"):
            raise ValueError(f"kind must be 'actuator' or 'encoder', got {kind!r}")
        if kind == "encoder" and angles_fn is None:
            raise ValueError("an encoder board needs angles_fn")
        import tty

        self.kind, self.angles_fn, self.rate_hz = kind, angles_fn, rate_hz
        self._master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        self._slave = slave
        self.pressure = np.zeros(3)
        self.received: list[framing.Frame] = []
        self._drop, self._stalled, self._alive = 0, False, True
        self.overflows = 0  # frames lost because the host was not reading (the pty buffer was full)
        self._seq = 0
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        threading.Thread(target=self._run, daemon=True).start()

    def _write(self, payload: bytes) -> None:
        frame = framing.encode(self._seq, payload)
        self._seq = (self._seq + 1) % 256
        with self._lock:
            if self._drop:
                self._drop -= 1
                return
        try:
            os.write(self._master, frame)
        except BlockingIOError:  # nobody reading: a UART without flow control loses the frame, as here
            self.overflows += 1

    def _run(self) -> None:
        dec = framing.Decoder()
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        os.set_blocking(self._master, False)
        while self._alive:
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                data = b""
            except OSError:
                return
            for f in dec.feed(data):
                self.received.append(f)
                if self.kind == "actuator" and not self._stalled:
                    try:
                        kind, (p,) = parse(f.payload)
                    except ValueError:
                        continue
                    if kind == "pressure":
                        self.pressure = p
                        self._write(b"K" + struct.pack("<B", f.seq))
            now = time.monotonic()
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

    def unplug(self) -> None:
        self._alive = False
        time.sleep(0.01)
        os.close(self._master)
        os.close(self._slave)

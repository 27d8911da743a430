"""EMG / IMU stream client in the shape of the Delsys Trigno SDK's TCP data ports, and a simulated base station.

The Trigno base station serves each data stream on its own TCP port as a continuous run of little-endian
float32 values, one frame per sample period with a fixed number of channels (16 sensors):
    EMG  port 50043: 16 float32 per frame (one per sensor, volts) at 1925.925 Hz
    AUX  port 50044: 144 float32 per frame (9 IMU channels × 16 sensors) at 148.148 Hz
`StreamClient(host, port, channels)` connects and `read()` returns every complete frame that has arrived as an
(n, channels) float32 array (partial frames are kept for the next call); a connection that closes raises
`StreamLost`. The stream has no frame markers, so a frame with a value that is not finite or beyond `max_abs`
(default `MAX_ABS`, far above EMG volts/mV, gyroscope deg/s or accelerometer g) is taken as a sign that stray
bytes have shifted the stream: the client drops it, and if the next `RESYNC_FRAMES` frames are not plausible
either, skips the smallest number of bytes (1 to 4·channels − 1) after which they are. Each implausible frame found
is counted in `.bad_frames` and every byte skipped in `.skipped_bytes`. (A shift by whole values, a
multiple of 4 bytes, swaps channels without making values implausible: no float stream without markers can tell.)
`SimulatedBase(port, channels, rate_hz, source)` is the device side: a thread that serves frames from
`source(n) -> (n, channels)` at `rate_hz` to one client at a time.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import numpy as np

EMG_PORT, AUX_PORT = 50043, 50044
EMG_HZ, AUX_HZ = 1925.925, 148.148
EMG_CHANNELS, AUX_CHANNELS = 16, 144
MAX_ABS = 1e4
RESYNC_FRAMES = 2


class StreamLost(ConnectionError):
    pass


class StreamClient:
    def __init__(self, host: str, port: int, channels: int = EMG_CHANNELS, timeout_s: float = 2.0,
                 max_abs: float = MAX_ABS):
        if channels < 1:
            raise ValueError(f"channels must be ≥ 1, got {channels}")
        if not 0 < max_abs < float("inf"):
            raise ValueError(f"max_abs must be positive and finite, got {max_abs}")
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as e:
            raise StreamLost(f"cannot connect to the Trigno stream at {host}:{port} ({e}); is the base station "
                             f"on and its SDK server started?") from e
        self._sock.setblocking(False)
        self.channels = channels
        self._frame = 4 * channels
        self._buf = bytearray()
        self.max_abs = max_abs
        self.frames = 0
        self.bad_frames = 0
        self.skipped_bytes = 0

    def read(self) -> np.ndarray:
        while True:
            try:
                chunk = self._sock.recv(1 << 16)
            except BlockingIOError:
                break
            except OSError as e:
                raise StreamLost(f"the Trigno stream failed: {e}") from e
            if not chunk:
                raise StreamLost("the Trigno stream closed the connection")
            self._buf += chunk
        out = []
        while True:
            x = self._frames(self._buf)
            bad = np.flatnonzero(~self._plausible(x))
            k = len(x) if not len(bad) else bad[0]
            out.append(x[:k])
            del self._buf[:k * self._frame]
            if not len(bad):
                break
            shift = self._resync()
            if shift is None:  # too few bytes yet to tell a shift from one bad frame
                break
            self.bad_frames += 1
            self.skipped_bytes += shift
            del self._buf[:shift]
        x = np.concatenate(out)
        self.frames += len(x)
        return x

    def _frames(self, buf) -> np.ndarray:
        n = len(buf) // self._frame
        return np.frombuffer(bytes(buf[:n * self._frame]), "<f4").reshape(n, self.channels).copy()

    def _plausible(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return (np.abs(x) <= self.max_abs).all(axis=1)

    def _resync(self) -> int | None:
        """Bytes to skip after a bad frame at the buffer's start: the frame itself if the frames after it are
        plausible, else the smallest shift after which they are (or the frame when none is); None while the buffer
        holds too little to decide."""
        need = (RESYNC_FRAMES + 1) * self._frame
        if len(self._buf) < need:
            return None
        for shift in (self._frame, *range(1, self._frame)):  # first: one bad frame in an aligned stream
            if self._plausible(self._frames(self._buf[shift:shift + RESYNC_FRAMES * self._frame])).all():
                return shift
        return self._frame

    def close(self) -> None:
        self._sock.close()


class SimulatedBase:
    """Serve `source(n)` frames (n, channels) at `rate_hz` on 127.0.0.1:port (0 = any free port)."""

    def __init__(self, source: Callable[[int], np.ndarray], channels: int = EMG_CHANNELS,
                 rate_hz: float = EMG_HZ, port: int = 0):
        self._server = socket.create_server(("127.0.0.1", port))
        self.port = self._server.getsockname()[1]
        self.source, self.channels, self.rate_hz = source, channels, rate_hz
        self._stalled, self._alive = False, True
        self._extra = b""
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while self._alive:  # one client at a time; the next may connect when it leaves (as the SDK's ports)
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            self._serve(conn)

    def _serve(self, conn) -> None:
        t0, sent = time.monotonic(), 0
        while self._alive:
            due = int((time.monotonic() - t0) * self.rate_hz) - sent
            if due > 0 and not self._stalled:
                x = np.asarray(self.source(due), "<f4").reshape(due, self.channels)
                try:
                    conn.sendall(self._extra + x.tobytes())
                except OSError:
                    conn.close()
                    return
                self._extra = b""
                sent += due
            elif self._stalled:
                t0, sent = time.monotonic(), 0
            time.sleep(0.002)
        conn.close()

    def inject(self, raw: bytes) -> None:
        """Send raw bytes before the next frames (e.g. a stray partial frame that shifts the stream)."""
        self._extra += raw

    def stall(self, stalled: bool = True) -> None:
        self._stalled = stalled

    def close(self) -> None:
        self._alive = False
        self._server.close()

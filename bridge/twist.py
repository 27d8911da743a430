"""`cmd_vel`-style twist messages over a thin TCP publish/subscribe bridge on loopback (numpy + sockets).

Message (64 bytes, little-endian; `struct` format "<4sId6d"):
    magic   4 bytes  b"TWST"
    seq     uint32   message counter from 0
    stamp   float64  seconds since the publisher started
    linear  3 × float64  (x, y, z) m/s  — a differential drive uses x only
    angular 3 × float64  (x, y, z) rad/s — a differential drive uses z only
the fields of ROS's geometry_msgs/Twist in order, so a ROS node can republish it on /cmd_vel with
    seq, stamp, lx, ly, lz, ax, ay, az = struct.unpack("<4sId6d", sock.recv(64))[1:]
(read exactly 64 bytes per message; see `Subscriber._read`).

`Publisher(port)` listens on 127.0.0.1 and sends every message to every connected subscriber without ever
blocking: a subscriber's socket is non-blocking, what it has not taken yet waits in its own backlog, and a
subscriber that has gone away or left more than `MAX_BACKLOG` messages unread is dropped (counted in
`.dropped`). `Subscriber(port)` connects and `receive()` returns the next `Twist`; its timeout covers the whole
message, bytes left by a timeout mid-message are kept for the next call, and bytes that do not start a message
are skipped (counted in `.skipped_bytes`) until the next magic.
"""

from __future__ import annotations

import dataclasses
import socket
import struct
import threading
import time

FORMAT = "<4sId6d"
SIZE = struct.calcsize(FORMAT)
MAGIC = b"TWST"
MAX_BACKLOG = 16  # messages a subscriber may leave unread before the publisher drops it


@dataclasses.dataclass(frozen=True)
class Twist:
    linear_x: float = 0.0
    angular_z: float = 0.0
    seq: int = 0
    stamp: float = 0.0

    def pack(self) -> bytes:
        return struct.pack(FORMAT, MAGIC, self.seq, self.stamp, self.linear_x, 0.0, 0.0, 0.0, 0.0, self.angular_z)

    @staticmethod
    def unpack(data: bytes) -> Twist:
        if len(data) != SIZE:
            raise ValueError(f"a twist message is {SIZE} bytes, got {len(data)}")
        magic, seq, stamp, lx, _, _, _, _, az = struct.unpack(FORMAT, data)
        if magic != MAGIC:
            raise ValueError(f"not a twist message (magic {magic!r}, expected {MAGIC!r})")
        return Twist(lx, az, seq, stamp)


class Publisher:
    """Serve twists on 127.0.0.1:port (port 0 = any free port; see `.port`)."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1"):
        self._server = socket.create_server((host, port))
        self.port = self._server.getsockname()[1]
        self._clients: list[tuple[socket.socket, bytearray]] = []  # (connection, bytes it has not taken yet)
        self.dropped = 0
        self._lock = threading.Lock()
        self._seq = 0
        self._t0 = time.monotonic()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setblocking(False)
            with self._lock:
                self._clients.append((conn, bytearray()))

    def wait_for_subscribers(self, n: int = 1, timeout_s: float = 5.0) -> None:
        end = time.monotonic() + timeout_s
        while self.n_subscribers < n:
            if time.monotonic() > end:
                raise TimeoutError(f"{self.n_subscribers} of {n} subscribers connected within {timeout_s} s")
            time.sleep(0.005)

    @property
    def n_subscribers(self) -> int:
        with self._lock:
            return len(self._clients)

    def publish(self, linear_x: float, angular_z: float) -> Twist:
        msg = Twist(float(linear_x), float(angular_z), self._seq, time.monotonic() - self._t0)
        data = msg.pack()
        with self._lock:
            alive = []
            for c, backlog in self._clients:
                backlog += data
                gone = False
                try:
                    del backlog[:c.send(backlog)]
                except BlockingIOError:
                    pass
                except OSError:
                    gone = True
                if gone or len(backlog) > SIZE * MAX_BACKLOG:
                    c.close()
                    self.dropped += 1
                else:
                    alive.append((c, backlog))
            self._clients = alive
        self._seq += 1
        return msg

    def close(self) -> None:
        self._server.close()
        with self._lock:
            for c, _ in self._clients:
                c.close()
            self._clients = []


class Subscriber:
    def __init__(self, port: int, host: str = "127.0.0.1", timeout_s: float = 5.0):
        if not 0 < timeout_s < float("inf"):
            raise ValueError(f"timeout_s must be positive and finite, got {timeout_s}")
        self._sock = socket.create_connection((host, port), timeout=timeout_s)
        self.timeout_s = timeout_s
        self._buf = bytearray()
        self.skipped_bytes = 0

    def _read(self) -> bytes:
        """The next SIZE bytes that start with the magic, within `timeout_s` for the whole message."""
        end = time.monotonic() + self.timeout_s
        while True:
            start = self._buf.find(MAGIC)
            if start < 0:  # keep a tail that may be the start of a magic
                start = max(0, len(self._buf) - len(MAGIC) + 1)
            self.skipped_bytes += start
            del self._buf[:start]
            if len(self._buf) >= SIZE:
                out = bytes(self._buf[:SIZE])
                del self._buf[:SIZE]
                return out
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no whole twist message within {self.timeout_s} s "
                                   f"({len(self._buf)} bytes of one kept)")
            self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(4096)
            except TimeoutError:
                continue
            if not chunk:
                raise ConnectionError("the twist publisher closed the connection")
            self._buf += chunk

    def receive(self) -> Twist:
        """The next message (blocks up to the timeout; raises TimeoutError when the stream stalls)."""
        return Twist.unpack(self._read())

    def close(self) -> None:
        self._sock.close()

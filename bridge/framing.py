"""The serial framing of the actuator and encoder boards: start byte, length, sequence number, payload, CRC.

Frame layout (all on the wire, little-endian):
    0xA5          start byte
    length        uint8, payload bytes (0–255)
    seq           uint8, sender's frame counter (wraps at 256)
    payload       `length` bytes
    crc           uint16, CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over length, seq and payload

`encode(seq, payload)` builds one frame. `Decoder.feed(data)` accepts any chunking of the byte stream and
returns the complete, checksum-valid frames in order; garbage between frames is skipped and a frame whose
checksum fails is dropped by resynchronising on the next start byte. `Decoder.stats` counts good frames,
skipped bytes, checksum failures and sequence gaps (frames lost on the way). numpy-free: pure bytes.
"""

from __future__ import annotations

import dataclasses

START = 0xA5
HEADER = 3  # start, length, seq
MAX_PAYLOAD = 255


def _table() -> list[int]:
    out = []
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        out.append(c & 0xFFFF)
    return out


_CRC = _table()


def crc16(data: bytes) -> int:
    c = 0xFFFF
    for b in data:
        c = ((c << 8) & 0xFFFF) ^ _CRC[((c >> 8) ^ b) & 0xFF]
    return c


def encode(seq: int, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the frame limit of {MAX_PAYLOAD}")
    body = bytes((len(payload), seq & 0xFF)) + payload
    return bytes((START,)) + body + crc16(body).to_bytes(2, "little")


@dataclasses.dataclass(frozen=True)
class Frame:
    seq: int
    payload: bytes


@dataclasses.dataclass
class Stats:
    frames: int = 0
    skipped_bytes: int = 0
    crc_errors: int = 0
    seq_gaps: int = 0  # frames missing between consecutive good frames (by sequence number)


class Decoder:
    def __init__(self):
        self._buf = bytearray()
        self._last_seq: int | None = None
        self.stats = Stats()

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        out = []
        while True:
            start = self._buf.find(START)
            if start < 0:
                self.stats.skipped_bytes += len(self._buf)
                self._buf.clear()
                return out
            if start:
                self.stats.skipped_bytes += start
                del self._buf[:start]
            if len(self._buf) < HEADER:
                return out
            n = self._buf[1]
            total = HEADER + n + 2
            if len(self._buf) < total:
                return out
            body = bytes(self._buf[1:HEADER + n])
            crc = int.from_bytes(self._buf[HEADER + n:total], "little")
            if crc != crc16(body):
                self.stats.crc_errors += 1
                self.stats.skipped_bytes += 1
                del self._buf[:1]  # resynchronise on the next start byte
                continue
            seq = body[1]
            if self._last_seq is not None:
                self.stats.seq_gaps += (seq - self._last_seq - 1) % 256
            self._last_seq = seq
            self.stats.frames += 1
            out.append(Frame(seq, body[2:]))
            del self._buf[:total]

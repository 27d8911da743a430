"""Writers of small BCI IV 2a files in the distributed formats, for the loader tests: GDF 2.10 and the .npz port."""

from __future__ import annotations

import struct

import numpy as np

from tasks.eeg import EEG_CHANNELS, EOG_CHANNELS


def write_npz(path, signals, etyp, epos0, edur, artifacts=None) -> None:
    """The .npz port: s (S, 25), etyp/epos/edur as (E, 1) columns, epos 1-based."""
    kw = {"s": signals, "etyp": np.asarray(etyp)[:, None], "epos": (np.asarray(epos0) + 1)[:, None],
          "edur": np.asarray(edur)[:, None]}
    if artifacts is not None:
        kw["artifacts"] = np.asarray(artifacts)[:, None]
    np.savez(path, **kw)


def write_gdf(path, signals_uv, etyp, epos0, edur, fs: int = 250) -> None:
    """GDF 2.10: int16 samples in 1 s records, µV (unit code 4275), event table mode 3 (1-based positions)."""
    s = np.asarray(signals_uv, np.float64)
    n_ch = s.shape[1]
    n_rec = -(-s.shape[0] // fs)
    s = np.concatenate([s, np.zeros((n_rec * fs - s.shape[0], n_ch))])
    phys_max = np.maximum(np.abs(s).max(0), 1e-3) * 1.01
    dig = np.round(s / phys_max * 32767).astype("<i2")
    names = [f"EEG-{c}" for c in EEG_CHANNELS] + list(EOG_CHANNELS)
    h = bytearray()
    h += b"GDF 2.10"
    h += b"X X".ljust(66, b" ") + bytes(10) + bytes(4)  # patient id, reserved, sadm/weight/height/ghi
    h += b"synthetic test file".ljust(64, b" ") + bytes(4) + bytes(12)  # recording id, vhsv, lat/long/alt
    h += struct.pack("<QQH", 0, 0, n_ch + 1) + bytes(6) + bytes(8) + bytes(6) + bytes(6) + bytes(24)
    h += struct.pack("<qIIH", n_rec, fs, fs, n_ch) + bytes(2)  # records, record length fs/fs = 1 s, channels
    assert len(h) == 256
    pack = lambda fmt, vals: b"".join(struct.pack(fmt, v) for v in vals)  # noqa: E731
    h += b"".join(n.encode().ljust(16, b" ") for n in names)
    h += bytes(80 * n_ch) + b"uV    " * n_ch + pack("<H", [4275] * n_ch)
    h += pack("<d", -phys_max) + pack("<d", phys_max) + pack("<d", [-32767.0] * n_ch) + pack("<d", [32767.0] * n_ch)
    h += bytes(68 * n_ch) + pack("<f", [100.0] * n_ch) + pack("<f", [0.5] * n_ch) + pack("<f", [50.0] * n_ch)
    h += pack("<i", [fs] * n_ch) + pack("<i", [3] * n_ch)  # samples per record, type int16
    h += bytes(12 * n_ch) + bytes([255] * n_ch) + bytes(19 * n_ch)
    assert len(h) == 256 * (n_ch + 1)
    data = dig.reshape(n_rec, fs, n_ch).transpose(0, 2, 1).tobytes()  # record-major, channel-major inside
    n_ev = len(etyp)
    ev = bytes([3]) + n_ev.to_bytes(3, "little") + struct.pack("<f", float(fs))
    ev += (np.asarray(epos0) + 1).astype("<u4").tobytes()
    ev += np.asarray(etyp).astype("<u2").tobytes() + np.zeros(n_ev, "<u2").tobytes()
    ev += np.asarray(edur).astype("<u4").tobytes()
    with open(path, "wb") as f:
        f.write(bytes(h) + data + ev)

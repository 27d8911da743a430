"""Heel-strike detection from a classifier's output stream: switches of the predicted class are detected
heel strikes, matched one-to-one to the reference within a tolerance.

`switches(pred, min_hold)`: sample indices where the debounced class changes (a new class must hold for
`min_hold` consecutive samples; the switch is stamped where that run is confirmed, i.e. when a device acting
on the stream would switch) and the class switched to. -1 samples (no prediction) are ignored.
`match(detected, det_class, reference, ref_class, tol)`: greedy in time order — each reference event takes
the earliest unused detection of the same resulting class within [ref − tol, ref + tol].
`scores(pred, heel_strikes, sides, fs, ...)`: precision, recall, F1 and the detection delays (ms, detection −
reference) of the matched events. A left heel strike switches to class 1, a right one to class 0 (see
`tasks.gait.labels`); the first heel strike of a recording has no switch before it and is not scored.
"""

from __future__ import annotations

import numpy as np


def switches(pred: np.ndarray, min_hold: int = 1) -> tuple[np.ndarray, np.ndarray]:
    if min_hold < 1:
        raise ValueError(f"min_hold must be ≥ 1, got {min_hold}")
    pred = np.asarray(pred)
    idx, cls = [], []
    state, run_cls, run = -1, -1, 0
    for t, c in enumerate(pred):
        if c < 0:
            continue
        run = run + 1 if c == run_cls else 1
        run_cls = c
        if run >= min_hold and c != state:
            if state >= 0:
                idx.append(t)
                cls.append(int(c))
            state = c
    return np.asarray(idx, np.int64), np.asarray(cls, np.int64)


def match(detected, det_class, reference, ref_class, tol: int) -> tuple[np.ndarray, np.ndarray]:
    """→ (matched reference indices, matched detection indices), one-to-one."""
    used = np.zeros(len(detected), bool)
    ref_i, det_i = [], []
    for i, (r, rc) in enumerate(zip(reference, ref_class, strict=True)):
        ok = np.flatnonzero(~used & (np.abs(np.asarray(detected) - r) <= tol) & (np.asarray(det_class) == rc))
        if ok.size:
            used[ok[0]] = True
            ref_i.append(i)
            det_i.append(ok[0])
    return np.asarray(ref_i, np.int64), np.asarray(det_i, np.int64)


def scores(pred: np.ndarray, heel_strikes: np.ndarray, sides: np.ndarray, fs: float, tol_s: float = 0.05,
           min_hold: int = 1, span: tuple[int, int] | None = None) -> dict:
    """pred (T,) classes (-1 = none); reference heel strikes (E,) samples with sides (E,). Only events inside
    `span` = [first, last] samples (default: the whole stream) count, excluding the first heel strike."""
    first, last = span if span is not None else (0, len(pred) - 1)
    det, det_c = switches(pred, min_hold)
    tol = int(round(tol_s * fs))
    keep = (heel_strikes > first) & (heel_strikes <= last)
    keep[np.flatnonzero(heel_strikes >= first)[:1]] = False
    ref, ref_c = heel_strikes[keep], 1 - sides[keep]
    dk = (det > first) & (det <= last + tol)
    det, det_c = det[dk], det_c[dk]
    ri, di = match(det, det_c, ref, ref_c, tol)
    tp = len(ri)
    precision = tp / len(det) if len(det) else 0.0
    recall = tp / len(ref) if len(ref) else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    delays = (det[di] - ref[ri]) * 1000.0 / fs
    return {"precision": precision, "recall": recall, "f1": f1, "n_reference": int(len(ref)),
            "n_detected": int(len(det)), "delays_ms": delays,
            "median_delay_ms": float(np.median(delays)) if tp else float("nan")}

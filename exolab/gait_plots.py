"""Plots of `exolab gait`: the thesis-style trace (acceleration, true/predicted class, heel strikes), training
curves, confusion matrices, detection delays, the units sweep and the stimulation pulse trains."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from learners import event_detection  # noqa: E402
from tasks import gait  # noqa: E402

_NODES = ("class 0: node 1 (left leg)", "class 1: node 2 (right leg)")


def trace(path, rec, result: dict, title: str, min_hold: int = 1, seconds: float = 12.0) -> None:
    """The first `seconds` of the labelled part of `rec`, as in the thesis's Figures 21–22."""
    first = int(rec.bouts[0, 0])
    sl = slice(max(0, first - int(0.5 * rec.fs)), min(rec.n_samples, first + int(seconds * rec.fs)))
    t = np.arange(rec.n_samples)[sl] / rec.fs
    fig, ax = plt.subplots(3, 1, figsize=(12, 7), sharex=True)
    mag = np.linalg.norm(rec.acc, axis=2)
    for s, name in enumerate(rec.sensors):
        ax[0].plot(t, mag[sl, s], lw=0.8, label=f"|acc| {name}")
    ax[0].set(ylabel="m/s²", title=title)
    ax[0].legend(fontsize=7, loc="upper right")
    y, p = gait.labels(rec)[sl].astype(float), result["stream"][sl].astype(float)
    y[y < 0], p[p < 0] = np.nan, np.nan
    ax[1].step(t, y + 0.04, where="post", lw=1.5, label="true")
    ax[1].step(t, p - 0.04, where="post", lw=1.0, label="predicted")
    ax[1].set(yticks=[0, 1], yticklabels=["node 1", "node 2"], ylabel="class")
    ax[1].legend(fontsize=7, loc="upper right")
    hs = rec.heel_strikes
    inside = (hs >= sl.start) & (hs < sl.stop)
    ax[2].vlines(hs[inside] / rec.fs, 0.5, 1.0, color="k", lw=1.2, label="reference heel strike")
    det, _ = event_detection.switches(result["stream"], min_hold)
    det = det[(det >= sl.start) & (det < sl.stop)]
    ax[2].vlines(det / rec.fs, 0.0, 0.5, color="tab:red", lw=1.2, label="detected (class switch)")
    ax[2].set(yticks=[], xlabel="time (s)")
    ax[2].legend(fontsize=7, loc="upper right", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def curves(path, c: dict, title: str) -> None:
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(c["train_acc"], label="train")
    ax[0].plot(c["val_acc"], "--", label="validation (last 20 %)")
    ax[0].set(xlabel="epoch", ylabel="accuracy", title=title)
    ax[0].legend(fontsize=8)
    ax[1].semilogy(c["lr"])
    ax[1].set(xlabel="epoch", ylabel="learning rate", title="plateau schedule")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def confusion(path, mat: np.ndarray, title: str) -> None:
    fig, ax = plt.subplots(figsize=(4, 3.6))
    ax.imshow(mat, cmap="Blues")
    for (i, j), v in np.ndenumerate(mat):
        ax.text(j, i, str(v), ha="center", va="center", fontsize=9)
    ax.set(xticks=[0, 1], yticks=[0, 1], xticklabels=["node 1", "node 2"], yticklabels=["node 1", "node 2"],
           xlabel="predicted", ylabel="true", title=f"{title}\n{100 * np.trace(mat) / max(mat.sum(), 1):.1f} %")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def delays(path, traces) -> None:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    by_exp: dict = {}
    for exp, _, r in traces:
        by_exp.setdefault(exp, []).append(r["events"]["delays_ms"])
    bins = np.arange(-55, 60, 10)
    for exp, ds in by_exp.items():
        d = np.concatenate(ds)
        if d.size:
            ax.hist(d, bins=bins, histtype="step", lw=1.5, label=f"{exp} (n = {d.size})")
    ax.set(xlabel="detection − reference heel strike (ms)", ylabel="matched heel strikes",
           title="detection delay of matched heel strikes (±50 ms window)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def units_sweep(path, rows: list[dict]) -> None:
    units = sorted({r["units"] for r in rows})
    acc = [np.mean([r["accuracy"] for r in rows if r["units"] == u]) for u in units]
    f1 = [np.mean([r["f1"] for r in rows if r["units"] == u]) for u in units]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(units, acc, "o-", label="accuracy")
    ax.plot(units, f1, "s--", label="heel-strike F1")
    ax.set(xlabel="LSTM units", ylabel="synthetic test walks (mean)", title="units sweep (cf. the thesis's Fig. 9)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def stimulation(path, rec, demo: dict, seconds: float = 4.0) -> None:
    first = int(rec.bouts[0, 0])
    t0, t1 = first / rec.fs, first / rec.fs + seconds
    fig, ax = plt.subplots(2, 1, figsize=(11, 4.5), sharex=True)
    sl = slice(first, min(rec.n_samples, first + int(seconds * rec.fs)))
    t = np.arange(rec.n_samples)[sl] / rec.fs
    mag = np.linalg.norm(rec.acc, axis=2)
    for s, name in enumerate(rec.sensors):
        ax[0].plot(t, mag[sl, s], lw=0.8, label=f"|acc| {name}")
    hs = rec.heel_strikes[(rec.heel_strikes >= sl.start) & (rec.heel_strikes < sl.stop)]
    ax[0].vlines(hs / rec.fs, *ax[0].get_ylim(), color="grey", lw=0.6)
    ax[0].set(ylabel="m/s²", title="decoded stream → TENS pulse trains (50 Hz) on the two child nodes")
    ax[0].legend(fontsize=7, loc="upper right")
    for n, pulses in enumerate(demo["pulse_times"]):
        p = pulses[(pulses >= t0) & (pulses < t1)]
        ax[1].vlines(p, n + 0.1, n + 0.9, lw=0.8, color=f"C{n + 2}")
    ax[1].set(yticks=[0.5, 1.5], yticklabels=["node 1", "node 2"], xlabel="time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

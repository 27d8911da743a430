"""Plots of `exolab tune`: the loss histories, and the rollouts before and after tuning."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mjx_models.exo3 import JOINTS  # noqa: E402


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_results(r: dict, out: pathlib.Path) -> list[pathlib.Path]:
    """loss_history.png and interaction_torque.png (elbow1) or step_responses.png (exo3)."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, h in r["tuning"].items():
        loss = np.atleast_2d(np.asarray(h["loss"]))
        acc = np.atleast_2d(np.asarray(h["accepted"]))
        labels = [f"{name}, {m:g} kg" for m in r["job"]["payloads_kg"]] if loss.shape[0] > 1 else [name]
        for row, ok, label in zip(loss, acc, labels, strict=True):
            line, = ax.plot(np.arange(1, row.size + 1), np.where(ok, row, np.nan), label=label)
            bad = np.flatnonzero(~ok)
            if bad.size:
                ax.plot(bad + 1, np.full(bad.size, np.nanmax(np.where(ok, row, np.nan))), "x", color=line.get_color())
    unit = "N·m (RMS interaction torque + smoothness)" if r["robot"] == "elbow1" else "step-response loss"
    ax.set(xlabel="optimiser step", ylabel=unit, title=f"tuning on {r['robot']} (× = rejected step)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    paths = [_save(fig, out / "loss_history.png")]
    if r["robot"] == "elbow1":
        paths.append(_plot_torque(r, out / "interaction_torque.png"))
        paths.append(_plot_prediction(r, out / "torque_prediction.png"))
        paths.append(_plot_confusion(r, out / "payload_confusion.png"))
    else:
        paths.append(_plot_steps(r, out / "step_responses.png"))
    return paths


def _plot_torque(r: dict, path: pathlib.Path) -> pathlib.Path:
    payloads = r["job"]["payloads_kg"]
    fig, axes = plt.subplots(len(payloads), 1, figsize=(9, 2.6 * len(payloads)), sharex=True, squeeze=False)
    n = int(round(2 * r["period_s"] / r["dt"]))  # the first two flexion-extensions
    for i, m in enumerate(payloads):
        ax = axes[i, 0]
        for name, tr in r["traces"].items():
            if "LSTM" in name or "FMG" in name or "no feed-forward" in name:
                continue  # keep the plot readable; the table has every variant
            ax.plot(tr["t"][i, :n], tr["tau_int"][i, :n], lw=1, label=name)
        ax.set(ylabel="interaction torque (N·m)", title=f"payload {m:g} kg")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, ncol=2)
    return _save(fig, path)


def _plot_prediction(r: dict, path: pathlib.Path) -> pathlib.Path:
    c = r["predictor_curve"]
    n = int(round(r["period_s"] / r["dt"]))
    t = np.arange(n) * r["dt"]
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(t, c["tau_id"][:n], label="inverse-dynamics torque τ[t+5]", lw=1.5)
    ax.plot(t, c["lstm"][:n], "--", label="LSTM prediction from τ[t−3..t]", lw=1)
    ax.plot(t[5:], c["tau_id"][: n - 5], ":", label="holding the last value τ[t]", lw=1)
    pr = r["predictor"]
    ax.set(xlabel="time (s)", ylabel="torque (N·m)",
           title=f"10 ms ahead, held-out 1.1 kg: LSTM RMSE {pr['lstm_rmse_nm']:.3f} N·m, hold {pr['hold_rmse_nm']:.3f}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _plot_confusion(r: dict, path: pathlib.Path) -> pathlib.Path:
    ps = r["payload_sensing"]
    m = np.asarray(ps["confusion"], float)
    frac = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    im = ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    labels = [f"{c:g}" for c in ps["classes_kg"]]
    ax.set_xticks(range(len(labels)), labels, fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set(xlabel="predicted payload (kg)", ylabel="true payload (kg)",
           title=f"FMG payload classifier, 5-fold: {100 * ps['accuracy']:.0f}% per sample")
    fig.colorbar(im, ax=ax, label="fraction of the true class")
    return _save(fig, path)


def _plot_steps(r: dict, path: pathlib.Path) -> pathlib.Path:
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5), sharey=True)
    p = r["protocol"]
    for name, c in r["curves"].items():
        q = np.rad2deg(np.asarray(c["q"]))  # (users, T, 3)
        t = (np.arange(q.shape[1]) + 1) * r["dt"]
        for j, ax in enumerate(axes):
            e = (q[:, :, j] - p["start_deg"][j]) / p["step_deg"]
            ax.plot(t, e.T, color="C0" if name.startswith("study") else "C1", lw=0.8, alpha=0.8)
    for j, ax in enumerate(axes):
        ax.axhspan(1 - p["band"], 1 + p["band"], color="k", alpha=0.1)
        ax.axhline(1 + p["max_overshoot"], color="C3", ls=":", lw=0.8)
        ax.axvline(p["max_settling_s"], color="C3", ls=":", lw=0.8)
        ax.set(xlabel="time (s)", title=JOINTS[j])
    axes[0].set_ylabel("step response (fraction of the step)")
    axes[0].plot([], [], color="C0", label="study Kp = 32, Kd = 4.5")
    axes[0].plot([], [], color="C1", label="tuned")
    axes[0].legend(fontsize=8)
    return _save(fig, path)

"""Plots of the personalisation job: learning curves and predicted vs true joint angles."""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tasks.signals import window_starts  # noqa: E402


def _band(ax, x, v, label, color, ls="-"):
    v = np.asarray(v, float)  # (epochs, seeds)
    m = v.mean(1)
    ax.plot(x, m, ls, color=color, label=label)
    if v.shape[1] > 1:
        ax.fill_between(x, m - v.std(1), m + v.std(1), color=color, alpha=0.2)


CURVE_BASELINES = ("constant acceleration", "ridge on window features (pooled)")


def curves(histories: dict, path: pathlib.Path, meta: dict, final: dict | None = None) -> pathlib.Path:
    """Train and test query loss against outer epoch for MAML, its encoders-only twin (when trained) and the pooled
    baseline (mean ± SD over seeds); the final test loss of the trivial and ridge baselines of `final` (the job's
    results["final"]) as horizontal lines."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=False)
    labels = {"maml": ("MAML adapted", "MAML before adaptation"), "pooled": ("pooled + fine-tune", "pooled standalone"),
              "maml_kinematics": ("MAML, encoders only, adapted", None)}
    for (name, (after, before)), color in zip(labels.items(), ("C0", "C1", "C2"), strict=True):
        if name not in histories:
            continue
        h = histories[name]
        ep = [r["epoch"] for r in h]
        _band(axes[0], ep, [r["train/query_loss"] for r in h], name, color)
        _band(axes[1], ep, [r["test/after"] for r in h], after, color)
        if before:
            _band(axes[1], ep, [r["test/before"] for r in h], before, color, "--")
    for name, color in zip(CURVE_BASELINES, ("k", "C3"), strict=True):
        if final and name in final:
            axes[1].axhline(float(np.mean(final[name]["mse"])), color=color, ls=":", label=name)
    axes[0].set_title("training query loss")
    axes[1].set_title(f"test tasks ({meta['scenario']})")
    for ax in axes:
        ax.set_xlabel("outer epoch")
        ax.set_ylabel("query MSE (z-scored targets²)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def prediction(dec, adapted, meta_params, ts, split, st, meta, path: pathlib.Path) -> pathlib.Path:
    """Sliding-window predictions (every meta['stride_samples']) of the first future sample on a held-out shot."""
    task, shot = int(split["test_tasks"][0]), int(np.asarray(split["test_shots"])[-1])
    n = int(ts.lengths[task, shot])
    x = (np.asarray(ts.signals[task, shot, :n]) - st[0][0]) / st[0][1]
    starts = window_starts(n, ts.window, ts.horizon, meta.get("stride_samples", 30))
    windows = jnp.stack([x[s:s + ts.window] for s in starts])
    truth = np.asarray(ts.targets[task, shot, :n])
    fs = meta["sample_hz"]
    t_pred = (starts + ts.window) / fs
    dims = min(3, truth.shape[1])
    fig, axes = plt.subplots(dims, 1, figsize=(10, 2.4 * dims), sharex=True, squeeze=False)
    preds = {}
    predict = jax.jit(jax.vmap(dec.apply, in_axes=(None, 0)))  # one program for both parameter sets
    for label, p in (("before adaptation", meta_params), ("MAML adapted (1 shot)", adapted)):
        y = predict(p, windows)[:, 0]  # (n_windows, D)
        preds[label] = np.asarray(y) * st[1][1] + st[1][0]
    scale, unit = (180 / np.pi, "deg") if meta["targets_in_rad"] else (1.0, "")
    names = ("shoulder flexion", "shoulder abduction", "elbow flexion") if meta["targets_in_rad"] else \
        [f"glove {i}" for i in range(dims)]
    for d in range(dims):
        ax = axes[d, 0]
        ax.plot(np.arange(n) / fs, truth[:, d] * scale, "k", lw=1.5, label="true")
        for (label, y), c in zip(preds.items(), ("C1", "C0"), strict=True):
            ax.plot(t_pred, y[:, d] * scale, color=c, lw=1, label=label)
        ax.set_ylabel(f"{names[d]} {unit}")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title(f"held-out repetition of {ts.task_names[task] if ts.task_names else task}")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""Plots of `exolab bci`: training curves, confusion matrices, the EEG-driven robot's path."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tasks.bci_drive import COMMANDS  # noqa: E402
from tasks.eeg import CLASSES  # noqa: E402

_COLOURS = {"turn_left": "tab:blue", "turn_right": "tab:orange", "forward": "tab:green", "stop": "tab:red"}


def curves(path, runs: dict, protocol: str) -> None:
    """runs: (decoder, optimiser, lr) -> {"train_acc", "val_acc", "train_loss", "val_loss": (F, epochs)}.
    One row per decoder (accuracy, loss), one colour per optimiser setting, so a grid's settings stay legible."""
    decoders = list(dict.fromkeys(k[0] for k in runs))
    colour = {s: f"C{i}" for i, s in enumerate(dict.fromkeys(k[1:] for k in runs))}
    fig, axes = plt.subplots(len(decoders), 2, figsize=(11, 0.6 + 3.2 * len(decoders)), squeeze=False)
    for row, dec in zip(axes, decoders, strict=True):
        for (name, opt, lr), c in runs.items():
            if name != dec:
                continue
            for ax, metric in zip(row, ("acc", "loss"), strict=True):
                for split, ls in (("train", "-"), ("val", "--")):
                    m = np.asarray(c[f"{split}_{metric}"])
                    ax.plot(m.mean(0), ls, color=colour[(opt, lr)], label=f"{opt} {lr:g} ({split})")
                    ax.fill_between(np.arange(m.shape[1]), m.min(0), m.max(0), alpha=0.1, color=colour[(opt, lr)])
        row[0].axhline(0.25, color="grey", lw=0.8, ls=":")
        row[0].set(ylabel="accuracy", title=f"{protocol}, {dec}: accuracy (mean over folds, band = min–max)")
        row[1].set(ylabel="cross-entropy (nats)", title=f"{protocol}, {dec}: loss")
        row[0].legend(fontsize=6, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel("epoch")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def confusions(path, mats: dict, protocol: str, classes=CLASSES) -> None:
    """mats: title (e.g. "eegnet adam 0.001") -> (4, 4) counts (rows true, columns predicted), pooled over folds."""
    n = len(mats)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 4.2 * rows), squeeze=False)
    short = [c.replace("_", " ") for c in classes]
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, (title, m) in zip(axes.flat[:n], mats.items(), strict=True):
        frac = m / np.maximum(m.sum(1, keepdims=True), 1)
        ax.imshow(frac, vmin=0, vmax=1, cmap="Blues")
        for i in range(4):
            for j in range(4):
                ax.text(j, i, f"{m[i, j]}", ha="center", va="center", fontsize=8,
                        color="white" if frac[i, j] > 0.5 else "black")
        ax.set(xticks=range(4), yticks=range(4), xticklabels=short, yticklabels=short, xlabel="predicted",
               ylabel="true", title=f"{protocol} {title}: {100 * np.trace(m) / m.sum():.1f} %".strip())
        ax.tick_params(axis="x", rotation=45, labelsize=7)
        ax.tick_params(axis="y", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def demo_path(path, driven: np.ndarray, bounds, decoded, ideal: np.ndarray, true) -> None:
    """driven (n, 3) poses with command boundaries `bounds`; ideal (m, 3) the path of the true commands."""
    fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.plot(ideal[:, 0], ideal[:, 1], color="grey", ls="--", lw=1.2, label="true commands")
    for k, (b0, b1) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        cmd = COMMANDS[decoded[k]]
        seg = driven[b0: b1 + 1]
        ax.plot(seg[:, 0], seg[:, 1], color=_COLOURS[cmd], lw=2.5)
        ok = decoded[k] == true[k]
        ax.annotate(f"{k + 1}{'' if ok else '✗'}", seg[-1, :2], fontsize=8, color="black" if ok else "red",
                    xytext=(3, 3), textcoords="offset points")
    for cmd, col in _COLOURS.items():
        ax.plot([], [], color=col, lw=2.5, label=f"decoded: {cmd.replace('_', ' ')}")
    ax.plot(*driven[0, :2], "ko", label="start")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal",
           title=f"EEG-driven diffdrive: {int(np.sum(np.array(decoded) == np.array(true)))}/{len(true)} windows "
                 "decoded right (✗ = wrong)")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

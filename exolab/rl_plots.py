"""Plots of `exolab rl`: the learning curve, and per environment what its evaluation measured."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_results(r: dict, out: pathlib.Path) -> list[pathlib.Path]:
    """learning_curve.png, plus fes_reach.png (reaches and the spasm test) or lap_success.png; returns the paths."""
    paths = []
    h = r["history"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([x["env_steps"] for x in h], [x["episode_return"] for x in h])
    ax.set(xlabel="environment steps", ylabel="training episode return", title=f"{r['algo']} on {r['env']}")
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out / "learning_curve.png"))
    ev = r["evaluation"]
    if "table1" in ev:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        dt = 0.05
        for i, (tg, curve) in enumerate(ev["curves"].items()):
            t = np.arange(len(curve)) * dt
            axes[0].plot(t, curve, color=f"C{i}", label=f"target {tg}°")
            axes[0].axhline(float(tg), color=f"C{i}", ls=":", lw=0.8)
        axes[0].set(xlabel="time (s)", ylabel="elbow angle (°)", title="reaches on the MJX arm (from 120°)")
        axes[0].legend(fontsize=8)
        s = ev["spasm"]
        t = np.arange(len(s["curve"])) * dt
        axes[1].plot(t, s["curve"], label="elbow angle")
        axes[1].axhline(s["target_deg"], color="k", ls=":", lw=0.8, label="target")
        axes[1].axvspan(s["onset_s"], s["onset_s"] + 0.5, color="C3", alpha=0.2, label="spasm")
        axes[1].axvline(s["onset_s"] + 2.0, color="C2", ls="--", lw=0.8, label="checked (2 s later)")
        axes[1].set(xlabel="time (s)", ylabel="elbow angle (°)", title="spasm test")
        axes[1].legend(fontsize=8)
        for a in axes:
            a.grid(alpha=0.3)
        paths.append(_save(fig, out / "fes_reach.png"))
    if "success_rate" in ev and "collision_steps_per_episode" not in ev:
        regions = [k for k, v in ev.items() if isinstance(v, dict)]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.bar(regions, [ev[k]["successes"] for k in regions])
        ax.axhspan(2, 3, color="C3", alpha=0.2, label="the thesis (2–3 in 10)")
        ax.set(ylim=(0, 10), ylabel="successes in 10 trials", title="laparoscope reaching by target region")
        ax.legend()
        paths.append(_save(fig, out / "lap_success.png"))
    return paths


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path

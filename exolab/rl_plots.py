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
        paths.append(_save(_fes_figure(ev), out / "fes_reach.png"))
    if "success_rate" in ev and "collision_steps_per_episode" not in ev:
        regions = [k for k, v in ev.items() if isinstance(v, dict)]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.bar(regions, [ev[k]["successes"] for k in regions])
        ax.axhspan(2, 3, color="C3", alpha=0.2, label="the thesis (2–3 in 10)")
        ax.set(ylim=(0, 10), ylabel="successes in 10 trials", title="laparoscope reaching by target region")
        if len(regions) > 4:  # quadrant × insertion depth (lap_reach): long labels
            ax.tick_params(axis="x", labelrotation=35, labelsize=7)
        ax.legend()
        paths.append(_save(fig, out / "lap_success.png"))
    return paths


def _fes_figure(ev: dict):
    """The study's Fig. 1 and 2 on the MJX arm: per target the 10 repetitions (settling times starred) over the
    pulse widths of the first; the spasm test's angle over its pulse widths and the subject's volitional drive."""
    dt = ev["dt"]
    targets = list(ev["trajectories"])
    fig, axes = plt.subplots(2, len(targets) + 1, figsize=(3.2 * (len(targets) + 1), 5.5), sharex="col",
                             gridspec_kw={"height_ratios": [2, 1]})
    for i, tg in enumerate(targets):
        tr, reps = ev["trajectories"][tg], ev["repetitions"][tg]
        ang, pw = np.asarray(tr["angle_deg"]), np.asarray(tr["pulse_width_us"])
        t = np.arange(ang.shape[1]) * dt
        for r, (a, m) in enumerate(zip(ang, reps, strict=True)):
            axes[0, i].plot(t, a, color="darkgreen" if r == 0 else "0.6", lw=1.4 if r == 0 else 0.7, zorder=3 - (r > 0))
            if np.isfinite(m["settling_s"]):
                k = int(round(m["settling_s"] / dt))
                axes[0, i].plot(t[k], a[k], "k*", ms=6, zorder=4)
        axes[0, i].axhline(float(tg), color="k", ls="--", lw=0.8)
        axes[0, i].set(title=f"target {tg}°", ylabel="elbow angle (°)" if i == 0 else None)
        tp = np.arange(pw.shape[1]) * dt
        axes[1, i].step(tp, pw[0, :, 0], where="post", color="r", label="biceps")
        axes[1, i].step(tp, pw[0, :, 1], where="post", color="k", label="triceps")
        axes[1, i].set(xlabel="time (s)", ylabel="pulse width (µs)" if i == 0 else None, ylim=(-10, 410))
    axes[1, 0].legend(fontsize=7)
    s = ev["spasm"]
    ang, pw, vol = (np.asarray(s[k]) for k in ("angle_deg", "pulse_width_us", "voluntary"))
    t, tp = np.arange(ang.size) * dt, np.arange(pw.shape[0]) * dt
    ax = axes[0, -1]
    ax.plot(t, ang, color="darkgreen")
    ax.axhline(s["target_deg"], color="k", ls="--", lw=0.8)
    ax.axvline(s["onset_s"], color="C3", lw=0.8, label=f"{s['kind']} spasm")
    ax.axvline(s["onset_s"] + s["check_s"], color="C2", ls="--", lw=0.8, label=f"checked {s['check_s']:g} s later")
    ax.set(title="spasm test")
    ax.legend(fontsize=7)
    ax = axes[1, -1]
    ax.step(tp, pw[:, 0], where="post", color="r")
    ax.step(tp, pw[:, 1], where="post", color="k")
    ax.set(xlabel="time (s)", ylim=(-10, 410))
    tw = ax.twinx()
    tw.plot(tp, vol[:, 0], color="r", ls=":", label="volitional biceps")
    tw.plot(tp, vol[:, 1], color="k", ls=":", label="volitional triceps")
    tw.set(ylim=(0, 1.05 * max(vol.max(), 1.0)), ylabel="volitional drive (× stimulated max.)")
    tw.legend(fontsize=7, loc="upper left")
    for a in axes.ravel():
        a.grid(alpha=0.3)
    return fig


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path

"""Figures of the scripted rollouts (one PNG per robot) and an optional rendered frame."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from exolab.demos import Demo  # noqa: E402


def _lines(ax, t, y, labels, ylabel, title=None, style="-"):
    for i, lab in enumerate(labels):
        ax.plot(t, y[:, i], style, lw=1.2, label=lab, color=f"C{i}")
    ax.set_ylabel(ylabel)
    ax.set_xlabel("time (s)")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)


def plot_exo3(d: Demo, ax_grid):
    names = ["shoulder flexion", "shoulder abduction", "elbow flexion"]
    for j, ax in enumerate(ax_grid[:3]):
        _lines(ax, d.time, d.series["q_deg"][..., j], d.labels, "angle (deg)", names[j])
        ax.plot(d.time, d.series["q_ref_deg"][:, 0, j], "k--", lw=1, label="reference")
    pressure = d.series["pressure_psi"][..., 0]
    _lines(ax_grid[3], d.time, pressure, d.labels, "pressure (psi)", "shoulder flexion pressure")
    ax_grid[0].legend(fontsize=7)


def plot_elbow1(d: Demo, ax_grid):
    _lines(ax_grid[0], d.time, d.series["exo_deg"], d.labels, "exo angle (deg)", "exoskeleton angle")
    ax_grid[0].plot(d.time, d.series["ref_deg"][:, 0], "k--", lw=1, label="wearer's intent")
    _lines(ax_grid[1], d.time, d.series["interaction_nm"], d.labels, "torque (N·m)", "interaction torque")
    rms = [d.summary[f"rms_interaction_nm[{lab}]"] for lab in d.labels]
    ax_grid[2].bar(range(len(rms)), rms, color=[f"C{i}" for i in range(len(rms))])
    ax_grid[2].set_xticks(range(len(rms)), [lab.replace(", ", "\n") for lab in d.labels], fontsize=7)
    ax_grid[2].set_ylabel("RMS interaction torque (N·m)")
    ax_grid[2].set_title("transparency: 4 conditions", fontsize=10)
    _lines(ax_grid[3], d.time, d.series["current_a"], d.labels, "current (A)", "motor current")
    ax_grid[0].legend(fontsize=7)


def plot_fes_elbow(d: Demo, ax_grid):
    _lines(ax_grid[0], d.time, d.series["angle_deg"], d.labels, "elbow angle (deg)", "elbow angle (spasm at 3 s)")
    ax_grid[0].axvspan(3.0, 3.5, color="0.85")
    _lines(ax_grid[1], d.time, d.series["activation"][..., 1], d.labels, "activation", "triceps activation")
    _lines(ax_grid[2], d.time, d.series["fitness"][..., 1], d.labels, "fitness", "triceps fatigue (1 = fresh)")
    ax_grid[3].axis("off")
    ax_grid[0].legend(fontsize=7)


def plot_laparoscope(d: Demo, ax_grid):
    _lines(ax_grid[0], d.time, d.series["distance_mm"], d.labels, "distance (mm)", "tip → target distance")
    ax_grid[0].axhline(15, color="k", ls="--", lw=1)
    ax_grid[0].set_yscale("log")
    _lines(ax_grid[1], d.time, d.series["roll_deg"], d.labels, "roll (deg)", "roll")
    _lines(ax_grid[2], d.time, d.series["pitch_deg"], d.labels, "pitch (deg)", "pitch")
    _lines(ax_grid[3], d.time, d.series["insertion_mm"], d.labels, "insertion (mm)", "insertion")


def plot_diffdrive(d: Demo, ax_grid):
    fig, gs = ax_grid[0].figure, ax_grid[0].get_gridspec()
    for a in ax_grid[:2]:
        a.remove()
    ax = fig.add_subplot(gs[0, :2])
    xy, mocap = d.series["xy_m"], d.extra["mocap_xy"]
    for i, lab in enumerate(d.labels):
        ax.plot(xy[:, i, 0], xy[:, i, 1], color=f"C{i}", lw=1.2, label=lab)
        ax.plot(*mocap[i, 0], "*", color=f"C{i}", ms=12)
        for o in mocap[i, 1:]:
            ax.add_patch(plt.Circle(o, d.extra["obstacle_radius_m"], color=f"C{i}", alpha=0.25))
    ax.plot(0, 0, "ko")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("paths (★ targets, discs obstacles of the same colour)", fontsize=10)
    ax.legend(fontsize=7)
    _lines(ax_grid[2], d.time, d.series["distance_m"], d.labels, "distance (m)", "distance to target")
    _lines(ax_grid[3], d.time, d.series["collision"], d.labels, "in collision", "collision flag")


PLOTTERS = {
    "exo3": plot_exo3,
    "elbow1": plot_elbow1,
    "fes_elbow": plot_fes_elbow,
    "laparoscope": plot_laparoscope,
    "diffdrive": plot_diffdrive,
}


def plot_demo(d: Demo, path: pathlib.Path) -> pathlib.Path:
    """Write the 2×2 figure of demo `d` to `path` (PNG)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    PLOTTERS[d.model](d, axes.ravel())
    fig.suptitle(f"{d.model}: {d.description}", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary_rows(demos: list[Demo]) -> list[list[str]]:
    rows = []
    for d in demos:
        headline = "; ".join(f"{k}={v:.3g}" for k, v in d.summary.items())
        rows.append(
            [
                d.model,
                str(d.batch),
                str(d.steps),
                f"{d.steps * d.robot.dt:.1f}",
                f"{d.wall_s:.2f}",
                f"{d.batch * d.steps / max(d.wall_s, 1e-9):,.0f}",
                "yes" if d.finite else "NO",
                headline,
            ]
        )
    return rows


SUMMARY_HEADER = ["model", "batch", "steps", "sim s", "wall s", "env-steps/s", "finite", "headline"]


def format_table(rows: list[list[str]], header=SUMMARY_HEADER) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header) - 1)]
    lines = []
    for r in [header, *rows]:
        lines.append("  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1])
    lines.insert(1, "-" * min(len(lines[0]) + 40, 160))
    return "\n".join(lines)


def np_summary(d: Demo) -> dict:
    return {
        "model": d.model, "description": d.description, "batch": d.batch, "steps": d.steps,
        "ctrl_dt_s": d.robot.dt, "wall_s": d.wall_s, "finite": d.finite,
        "summary": {k: float(np.asarray(v)) for k, v in d.summary.items()},
    }

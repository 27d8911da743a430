"""Offscreen frames of each robot at its reset state, run in a child process.

GL context creation can abort the whole process on a headless machine, so
`render_frames` runs this module as a subprocess and reports per model either
the PNG path or why rendering was unavailable.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys


def render_frames(models: list[str], out: pathlib.Path, timeout_s: float = 120.0) -> dict[str, str]:
    """Render each model's reset state to out/<model>_frame.png; returns model -> path or reason."""
    env = dict(os.environ)
    if "MUJOCO_GL" not in env and not env.get("DISPLAY"):
        env["MUJOCO_GL"] = "egl"
    cmd = [sys.executable, "-m", "exolab.render", str(out), *models]
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {m: f"offscreen rendering timed out after {timeout_s:.0f} s" for m in models}
    status = {}
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            status.update(json.loads(line))
    for m in models:
        if m not in status:
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1][:100]
            status[m] = f"offscreen rendering unavailable (MUJOCO_GL={env['MUJOCO_GL']}: {tail})"
    return status


def _main(out: str, models: list[str]) -> None:
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco
    from mujoco import mjx

    from mjx_models import load

    for name in models:
        robot = load(name)
        data = mjx.get_data(robot.mj_model, jax.jit(robot.reset)(jax.random.PRNGKey(0)).data)
        with mujoco.Renderer(robot.mj_model, 360, 480) as renderer:
            renderer.update_scene(data, camera="overview")
            path = pathlib.Path(out) / f"{name}_frame.png"
            plt.imsave(path, renderer.render())
        print(json.dumps({name: str(path)}), flush=True)


if __name__ == "__main__":
    _main(sys.argv[1], sys.argv[2:])

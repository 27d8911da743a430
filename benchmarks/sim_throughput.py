"""Env-steps per second of every robot against batch size, with native MuJoCo as the baseline.

Each figure times `jit(vmap(scan(step)))` over `--steps` control steps (zero
actions), after two warm-up calls, best of `--repeats`. "env-steps" are control
periods (ctrl_dt); "physics steps" are MJX steps (ctrl_dt / sim_dt of them per
env-step). The baseline in the same run is native MuJoCo's `mj_step`,
single-threaded on this host's CPU, on the same MjModel (physics only: our
JAX-side actuator models — pressure lag, muscles — are not in it).

    python benchmarks/sim_throughput.py                         # CPU defaults
    python benchmarks/sim_throughput.py --batches 1,1024,8192,32768 --json out.json   # GPU
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_models import ALL_MODELS, load


def native_steps_per_s(mj_model: mujoco.MjModel, seconds: float = 1.0) -> float:
    """Single-threaded native MuJoCo physics steps per second on the same model."""
    data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, data)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            mujoco.mj_step(mj_model, data)
        n += 200
    return n / (time.perf_counter() - t0)


def mjx_env_steps_per_s(robot, batch: int, steps: int, repeats: int) -> tuple[float, float]:
    """(env-steps/s, compile seconds) of the batched, jitted rollout."""

    def rollout(keys):
        state = jax.vmap(robot.reset)(keys)
        action = jnp.zeros((batch, robot.action_size), jnp.float32)

        def body(s, _):
            return jax.vmap(robot.step)(s, action), None

        return jax.lax.scan(body, state, None, length=steps)[0].obs

    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    t0 = time.perf_counter()
    fn = jax.jit(rollout).lower(keys).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(fn(keys))
    jax.block_until_ready(fn(keys))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(keys))
        best = min(best, time.perf_counter() - t0)
    return batch * steps / best, compile_s


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", default=",".join(ALL_MODELS))
    p.add_argument("--batches", default="1,64,1024", help="comma-separated batch sizes")
    p.add_argument("--steps", type=int, default=50, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default="", help="also write the rows to this JSON file")
    args = p.parse_args()

    dev = jax.devices()[0]
    print(f"device: {dev.platform} {dev.device_kind} | jax {jax.__version__} | mujoco {mujoco.__version__} "
          f"| host {platform.processor() or platform.machine()}")
    header = f"{'model':12s} {'batch':>6s} {'env-steps/s':>12s} {'physics/s':>12s} {'native 1-thread phys/s':>23s} " \
             f"{'MJX/native':>10s} {'compile s':>9s}"
    print(header)
    print("-" * len(header))
    rows = []
    for name in args.models.split(","):
        robot = load(name)
        native = native_steps_per_s(robot.mj_model)
        for batch in (int(b) for b in args.batches.split(",")):
            env_rate, compile_s = mjx_env_steps_per_s(robot, batch, args.steps, args.repeats)
            phys = env_rate * robot.n_substeps
            rows.append({"model": name, "batch": batch, "env_steps_per_s": env_rate, "physics_steps_per_s": phys,
                         "native_physics_steps_per_s": native, "ratio_vs_native": phys / native,
                         "compile_s": compile_s, "device": f"{dev.platform} {dev.device_kind}"})
            print(f"{name:12s} {batch:6d} {env_rate:12,.0f} {phys:12,.0f} {native:23,.0f} {phys / native:10.2f} "
                  f"{compile_s:9.1f}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()

"""Time per tuning step (forward-mode gradient of the whole rollout + optimiser update) against the number
of conditions in the batch, for the elbow1 admittance tuning (`exolab tune --robot elbow1`'s objective).

Each batch size runs the conditions vmapped in one program; the baseline in the same process evaluates
the same conditions one at a time through the single-condition program (a Python loop over conditions).
Conditions are payloads spread over 0–1.5 kg.

    python benchmarks/tune_speed.py                         # this CPU
    python benchmarks/tune_speed.py --conditions 1,16,256,1024 --cycles 2   # on a GPU
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from bench_timing import compile_and_mean

from exolab.tune import elbow_objective, per_payload_params
from learners.tune import TuneConfig, make_tuner
from mjx_models.registry import load
from tasks import transparency as T


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--conditions", default="1,2,4,8,16", help="comma-separated batch sizes")
    p.add_argument("--cycles", type=int, default=1, help="flexion-extensions per rollout (2 s each)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--loop-max", type=int, default=16, help="largest batch also timed as a Python loop")
    a = p.parse_args()
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
    robot = load("elbow1")
    proto = T.Protocol(cycles=a.cycles)
    evaluate = make_tuner(elbow_objective(robot, proto, lambda r, c: per_payload_params(r)),
                          TuneConfig(per_condition=True))[0]
    raw = {"M": jnp.float32(np.log(np.expm1(0.1))), "D": jnp.float32(np.log(np.expm1(0.01))), "ff": jnp.float32(1)}
    one = jax.jit(evaluate)
    batched = jax.jit(jax.vmap(evaluate))
    steps = int(round(proto.duration_s / robot.dt))
    print(f"rollout: {steps} control steps of 2 ms, 3 parameters (forward mode)\n\n"
          "| conditions | compile s | step ms (vmapped) | ms per condition | Python loop step ms | vmapped vs loop |\n"
          "|---|---|---|---|---|---|", flush=True)
    for n in (int(x) for x in a.conditions.split(",")):
        conds = T.conditions(np.linspace(0.0, 1.5, n))
        params = jax.tree.map(lambda x, n=n: jnp.broadcast_to(x, (n,)), raw)
        c, e = compile_and_mean(batched, params, conds, repeats=a.repeats)
        loop = "—"
        ratio = "—"
        if n <= a.loop_max:
            singles = [jax.tree.map(lambda x, i=i: x[i], conds) for i in range(n)]
            jax.block_until_ready(one(raw, singles[0]))

            def run_loop(singles=singles):
                return [one(raw, s)[0] for s in singles]

            _, e_loop = compile_and_mean(run_loop, repeats=a.repeats)
            loop, ratio = f"{e_loop * 1e3:.0f}", f"{e_loop / e:.1f}×"
        print(f"| {n} | {c:.1f} | {e * 1e3:.0f} | {e * 1e3 / n:.1f} | {loop} | {ratio} |", flush=True)


if __name__ == "__main__":
    main()

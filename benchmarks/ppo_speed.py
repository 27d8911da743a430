"""PPO speed: environment steps per second and wall time to reward, exolab's PPO against Brax's own trainer.

For each task, exolab's PPO (`learners.ppo`, the `exolab rl` defaults) trains in chunks; after each chunk a
greedy evaluation on 128 episodes (wall time included) checks the reward threshold. Brax's
`brax.training.agents.ppo.train` (FES only: it has no discrete policies) runs on the same environment with the
same env-steps per update, epochs, learning rate and policy size, in the same process, its own evaluations
reporting the same greedy return. Brax 0.14.2's trainer calls `jax.device_put_replicated`, removed in jax 0.10:
on such a jax this script defines it through `jax.device_put` with a `NamedSharding` before importing Brax
(DESIGN.md); in an environment with a jax that still has it (0.9.2, below) Brax runs unpatched.

    python benchmarks/ppo_speed.py                          # CartPole-v1 and FES (MJX arm), + Brax on FES
    python benchmarks/ppo_speed.py --tasks fes --no-brax
    python benchmarks/ppo_speed.py --throughput 4,64,1024  # env-steps/s of one PPO iteration vs num_envs

Brax unpatched, in a separate environment with jax 0.9.2 (it still has device_put_replicated):
    python -m venv /tmp/braxenv && /tmp/braxenv/bin/pip install jax==0.9.2 jaxlib==0.9.2 flax==0.12.6 optax==0.2.9 \
        mujoco==4.0.1 mujoco-mjx==3.17.0 brax==0.14.2 orbax-checkpoint==0.12.13 gymnax==1.0.1 scipy tqdm matplotlib \
        && /tmp/braxenv/bin/pip install --no-deps -e .
    /tmp/braxenv/bin/python benchmarks/ppo_speed.py --tasks fes --max-steps 1000000
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from exolab.rl import DEFAULTS
from learners.ppo import make_inference_fn, make_train
from learners.rl_eval import episode_returns
from tasks.rl import make
from tasks.rl.fes_reach import FesReach

THRESHOLDS = {"cartpole": 475.0, "fes": -0.6}  # greedy return; fes: 60 steps of −(φ*−φ)² rad², training targets


def _env(task):
    return make("cartpole") if task == "cartpole" else FesReach()


def ours_time_to_reward(task: str, max_steps: int, threshold: float, chunk: int) -> dict:
    env = _env(task)
    cfg = dataclasses.replace(DEFAULTS[task], total_timesteps=max_steps)
    ppo = make_train(cfg, env)
    horizon = env.max_steps if task == "cartpole" else 60
    ev = jax.jit(lambda p, s, k: episode_returns(env, make_inference_fn(ppo)(p, s), k, horizon)[0].mean())
    it = jax.jit(ppo.iterate, static_argnums=1)
    t0 = time.perf_counter()
    ts = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    curve, solved = [], None
    while int(ts.update) < cfg.num_updates:
        ts, _ = it(ts, min(chunk, cfg.num_updates - int(ts.update)))
        r = float(ev(ts.params, ts.obs_stats, jax.random.split(jax.random.PRNGKey(1), 128)))
        steps, wall = int(ts.update) * cfg.batch_size, time.perf_counter() - t0
        curve.append((steps, wall, r))
        if r >= threshold:
            solved = (steps, wall)
            break
    return {"curve": curve, "solved": solved}


def ours_throughput(task: str, num_envs: int, repeats: int = 3) -> float:
    """Env-steps/s of PPO iterations (rollout + learning) after compilation."""
    env = _env(task)
    cfg = dataclasses.replace(DEFAULTS[task], num_envs=num_envs, num_minibatches=4)
    ppo = make_train(cfg, env)
    it = jax.jit(ppo.iterate, static_argnums=1)
    ts = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    for _ in range(2):  # two warm-up calls: fresh and committed inputs compile separately
        ts, m = it(ts, 2)
    jax.block_until_ready(m)
    t = time.perf_counter()
    for _ in range(repeats):
        ts, m = it(ts, 2)
    jax.block_until_ready(m)
    return repeats * 2 * cfg.batch_size / (time.perf_counter() - t)


def brax_time_to_reward(max_steps: int, threshold: float, num_evals: int) -> dict:
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    if not hasattr(jax, "device_put_replicated"):
        def device_put_replicated(x, devices):
            sh = NamedSharding(Mesh(np.array(devices), ("d",)), P("d"))
            return jax.tree.map(lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sh), x)

        jax.device_put_replicated = device_put_replicated
    from brax.training.agents.ppo import networks
    from brax.training.agents.ppo import train as brax_ppo

    c = DEFAULTS["fes"]
    curve, t0 = [], time.perf_counter()

    def progress(step, metrics):
        curve.append((int(step), time.perf_counter() - t0, float(metrics["eval/episode_reward"])))

    brax_ppo.train(
        environment=FesReach(), num_timesteps=max_steps, episode_length=60, num_envs=c.num_envs,
        batch_size=c.num_envs, num_minibatches=c.num_minibatches, unroll_length=c.num_steps // c.num_minibatches,
        num_updates_per_batch=c.update_epochs, learning_rate=c.lr, entropy_cost=c.ent_coef,
        discounting=c.gamma, gae_lambda=c.gae_lambda, clipping_epsilon=c.clip_eps,
        normalize_observations=True, num_evals=num_evals, num_eval_envs=128, seed=0, progress_fn=progress,
        network_factory=functools.partial(networks.make_ppo_networks, policy_hidden_layer_sizes=c.actor_hidden,
                                          value_hidden_layer_sizes=c.critic_hidden))
    solved = next(((s, w) for s, w, r in curve if r >= threshold), None)
    return {"curve": curve, "solved": solved}


def _fmt(res: dict) -> str:
    if res["solved"] is None:
        best = max(r for _, _, r in res["curve"])
        steps, wall, _ = res["curve"][-1]
        return f"not reached (best greedy return {best:.2f} after {steps:,} steps, {wall:.0f} s)"
    s, w = res["solved"]
    return f"{w:.1f} s, {s:,} env-steps"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="cartpole,fes")
    p.add_argument("--max-steps", type=int, default=2_000_000, help="env-steps budget per training")
    p.add_argument("--chunk", type=int, default=10, help="PPO iterations between evaluations")
    p.add_argument("--no-brax", action="store_true", help="skip Brax's trainer")
    p.add_argument("--brax-evals", type=int, default=40)
    p.add_argument("--threshold", type=str, action="append", default=[],
                   help="TASK=VALUE greedy-return threshold override (repeatable)", metavar="TASK=VALUE")
    p.add_argument("--curves", action="store_true", help="also print every (env-steps, wall s, return) point")
    p.add_argument("--throughput", default="", help="comma-separated num_envs for the steps/s table")
    a = p.parse_args()
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
    print("\n| task | learner | time to greedy return ≥ threshold |\n|---|---|---|")
    thresholds = {**THRESHOLDS, **{k: float(v) for k, v in (t.split("=") for t in a.threshold)}}
    curves = []
    for task in a.tasks.split(","):
        thr = thresholds[task]
        res = ours_time_to_reward(task, a.max_steps, thr, a.chunk)
        curves.append((task, "exolab", res["curve"]))
        print(f"| {task} (≥ {thr}) | exolab PPO | {_fmt(res)} |", flush=True)
        if task == "fes" and not a.no_brax:
            res = brax_time_to_reward(a.max_steps, thr, a.brax_evals)
            curves.append((task, "brax", res["curve"]))
            print(f"| {task} (≥ {thr}) | Brax ppo.train | {_fmt(res)} |", flush=True)
    if a.curves:
        for task, who, curve in curves:
            print(f"\n{task} {who}: " + "; ".join(f"{s:,} steps {w:.1f} s {r:.2f}" for s, w, r in curve))
    if a.throughput:
        print("\n| task | num_envs | PPO env-steps/s (rollout + update) |\n|---|---|---|")
        for task in a.tasks.split(","):
            for n in (int(x) for x in a.throughput.split(",")):
                print(f"| {task} | {n} | {ours_throughput(task, n):,.0f} |", flush=True)


if __name__ == "__main__":
    main()

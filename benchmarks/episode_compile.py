"""Compile time of the N-way K-shot episode sampler, against the per-task vmapped draws it replaced.

Every MAML, pooled and evaluation program samples its episode inside jit, so the sampler's compile time is
paid once per program (each sweep configuration, each test). `tasks.taskset.sample_episode` takes all its
randomness from one uniform draw; the baseline below is the earlier sampler, one `choice` for the tasks
and, vmapped over tasks and shots, a split key, a `permutation` and a `randint` each (the same distribution).
Shapes are the study's dataset (112 tasks × 5 shots, 21 channels, window 481); nothing is allocated.

    python benchmarks/episode_compile.py
    python benchmarks/episode_compile.py --configs 12x1x16,5x4x16 --repeats 3
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from tasks.taskset import Episode, TaskSet, check_episode, sample_episode, sample_windows


def per_task_sampler(key, ts, task_pool, n_way, k_shot, windows_per_shot, shot_pool):
    """The earlier sampler: per-task keys, permutations and randint draws under vmap."""
    check_episode(n_way, k_shot, task_pool.shape[0], shot_pool.shape[0])
    k_task, k_rest = jax.random.split(key)
    tasks = jax.random.choice(k_task, task_pool, (n_way,), replace=False)

    def per_task(k, task):
        k_perm, k_s, k_q = jax.random.split(k, 3)
        shots = jax.random.permutation(k_perm, shot_pool)
        sx, sy = sample_windows(ts, k_s, task, shots[:k_shot], windows_per_shot)
        qx, qy = sample_windows(ts, k_q, task, shots[k_shot:], windows_per_shot)
        return sx, sy, qx, qy

    return Episode(*jax.vmap(per_task)(jax.random.split(k_rest, n_way), tasks), tasks)


def compile_s(sampler, ts, n_way, k_shot, m, n_pool) -> float:
    spec = jax.ShapeDtypeStruct
    args = (jax.random.PRNGKey(0), ts, spec((n_pool,), jnp.int32), spec((5,), jnp.int32))
    t = time.perf_counter()
    jax.jit(lambda k, ts, tp, sp: sampler(k, ts, tp, n_way, k_shot, m, sp)).lower(*args).compile()
    return time.perf_counter() - t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", default="12x1x16,5x1x16,10x4x16,14x1x32",
                   help="comma-separated NxKxM: N-way, K-shot, windows per shot (14x1x32: an evaluation)")
    p.add_argument("--repeats", type=int, default=2, help="compiles per sampler and configuration (median)")
    a = p.parse_args()
    L = 45_000  # padded stream length of the study's dataset (about 23 s at 1925 Hz)
    f32 = jnp.float32
    ts = TaskSet(jax.ShapeDtypeStruct((112, 5, L, 21), f32), jax.ShapeDtypeStruct((112, 5, L, 3), f32),
                 jax.ShapeDtypeStruct((112, 5), jnp.int32), 481, 100, 20)
    print(f"backend {jax.default_backend()}, jax {jax.__version__}; compile seconds (median of {a.repeats})")
    print("| N-way K-shot × windows | per-task draws (before) | one draw (sample_episode) | ratio |")
    print("|---|---|---|---|")
    for cfg in a.configs.split(","):
        n, k, m = (int(v) for v in cfg.split("x"))
        n_pool = max(n, 42)
        old = np.median([compile_s(per_task_sampler, ts, n, k, m, n_pool) for _ in range(a.repeats)])
        new = np.median([compile_s(sample_episode, ts, n, k, m, n_pool) for _ in range(a.repeats)])
        print(f"| {n}-way {k}-shot × {m} | {old:.2f} | {new:.2f} | {old / new:.1f}× |", flush=True)


if __name__ == "__main__":
    main()

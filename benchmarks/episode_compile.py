"""Compile time of the N-way K-shot episode sampler, against the per-task vmapped draws it replaced.

Every MAML, pooled and evaluation program samples its episode inside jit, so the sampler's compile time is
paid once per program (each sweep configuration, each test). `tasks.taskset.sample_episode` takes all its
randomness from one uniform draw; the baseline below is the earlier sampler, one `choice` for the tasks
and, vmapped over tasks and shots, a split key, a `permutation` and a `randint` each (the same distribution).
Shapes are the study's dataset (112 tasks × 5 shots, 21 channels, window 481); nothing is allocated.

    python benchmarks/episode_compile.py
    python benchmarks/episode_compile.py --configs 12x1x16,5x4x16 --repeats 3
    python benchmarks/episode_compile.py --maml    # also a whole MAML outer epoch with each sampler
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


def compile_s(sampler, ts, n_way, k_shot, m, n_pool, then=lambda state, episode: episode, state=None) -> float:
    """Seconds to compile `sampler`, followed by `then(state, episode)` (state: abstract; default: nothing)."""
    spec = jax.ShapeDtypeStruct
    f = lambda st, k, ts, tp, sp: then(st, sampler(k, ts, tp, n_way, k_shot, m, sp))  # noqa: E731
    t = time.perf_counter()
    jax.jit(f).lower(state, jax.random.PRNGKey(0), ts, spec((n_pool,), jnp.int32), spec((5,), jnp.int32)).compile()
    return time.perf_counter() - t


def maml_rows(ts, n, k, m) -> None:
    """Compile seconds of one second-order MAML outer epoch (attention CNN-LSTM) with each sampler."""
    from learners.maml import MAMLConfig, decoder_predict, make_maml
    from learners.networks.decoders import make_decoder

    dec = make_decoder("attention_cnn_lstm", ts.horizon // ts.target_stride, 3)
    maml = make_maml(MAMLConfig(n_way=n, k_shot=k, windows_per_shot=m), decoder_predict(dec))
    state = jax.eval_shape(lambda: maml.init(dec.init(jax.random.PRNGKey(0), jnp.zeros((ts.window, 21)))))
    old = compile_s(per_task_sampler, ts, n, k, m, max(n, 42), maml.update, state)
    new = compile_s(sample_episode, ts, n, k, m, max(n, 42), maml.update, state)
    print(f"| MAML outer epoch, {n}-way {k}-shot × {m} ({dec.hparams.get('conv', 'xla')} conv) | {old:.1f} | "
          f"{new:.1f} | {old / new:.2f}× |", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", default="12x1x16,5x1x16,10x4x16,14x1x32",
                   help="comma-separated NxKxM: N-way, K-shot, windows per shot (14x1x32: an evaluation)")
    p.add_argument("--repeats", type=int, default=2, help="compiles per sampler and configuration (median)")
    p.add_argument("--maml", action="store_true", help="also compile a whole MAML outer epoch (first config)")
    a = p.parse_args()
    L = 45_000  # a padded stream of about 23 s at 1925 Hz, near the study's; compile time hardly depends on it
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
    if a.maml:
        maml_rows(ts, *(int(v) for v in a.configs.split(",")[0].split("x")))


if __name__ == "__main__":
    main()

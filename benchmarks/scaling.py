"""Strong and weak scaling over devices: MAML outer-epoch time and PPO env-steps/s for 1, 2, 4, 8 devices.

Strong: the same meta-batch (`--maml-tasks`) or environment count (`--ppo-envs`) split over more devices.
Weak: `--maml-tasks-per-device` / `--ppo-envs-per-device` on each device. Efficiency is relative to 1 device
measured in the same run: strong = t₁ / (n · tₙ), weak = t₁ / tₙ (for PPO the same on steps/s).

    python benchmarks/scaling.py                                   # every device this machine has
    XLA_FLAGS=--xla_force_host_platform_device_count=8 python benchmarks/scaling.py --small   # CPU smoke run
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from exolab.rl import DEFAULTS
from learners.maml import MAMLConfig, decoder_predict, make_maml
from learners.networks.decoders import make_decoder
from learners.ppo import make_train
from learners.sharding import device_mesh, maml_over_devices, ppo_over_devices
from tasks import myo
from tasks.rl.fes_reach import FesReach
from tasks.taskset import normalise, stats


def _best(f, repeats):
    jax.block_until_ready(f())
    jax.block_until_ready(f())  # fresh and committed inputs compile separately
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f())
        ts.append(time.perf_counter() - t)
    return min(ts)


def maml_epoch_s(ts, n_dev: int, n_way: int, repeats: int) -> float:
    dec = make_decoder("attention_cnn_lstm", ts.horizon // ts.target_stride, ts.targets.shape[-1])
    maml = maml_over_devices(make_maml(MAMLConfig(n_way=n_way), decoder_predict(dec)), device_mesh(n_dev))
    state = maml.init(dec.init(jax.random.PRNGKey(0), ts.signals[0, 0, : ts.window]))
    step = jax.jit(maml.outer_step)
    tasks, shots = jnp.arange(ts.n_tasks), jnp.arange(ts.n_shots)
    return _best(lambda: step(state, ts, tasks, shots, jax.random.PRNGKey(1))[0], repeats)


def ppo_steps_per_s(n_dev: int, num_envs: int, repeats: int) -> float:
    cfg = dataclasses.replace(DEFAULTS["fes"], num_envs=num_envs)
    ppo = make_train(cfg, FesReach())
    ts, step = ppo_over_devices(ppo, jax.jit(ppo.init)(jax.random.PRNGKey(0)), device_mesh(n_dev))
    return 2 * cfg.batch_size / _best(lambda: step(ts, 2)[1]["env_steps"], repeats)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--devices", default="1,2,4,8", help="device counts (those above the machine's are skipped)")
    p.add_argument("--small", action="store_true", help="the small myo dataset and small batches (CPU)")
    p.add_argument("--maml-tasks", type=int, help="strong scaling meta-batch (default 112; 16 with --small)")
    p.add_argument("--maml-tasks-per-device", type=int, help="weak scaling (default 14; 2 with --small)")
    p.add_argument("--ppo-envs", type=int, help="strong scaling environments (default 8192; 64 with --small)")
    p.add_argument("--ppo-envs-per-device", type=int, help="weak scaling (default 4096; 8 with --small)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    small = a.small
    tasks = a.maml_tasks or (16 if small else 112)
    tpd = a.maml_tasks_per_device or (2 if small else 14)
    envs = a.ppo_envs or (64 if small else 8192)
    epd = a.ppo_envs_per_device or (8 if small else 4096)
    devs = [n for n in (int(x) for x in a.devices.split(",")) if n <= len(jax.devices())]
    print(f"devices: {len(jax.devices())} × {jax.devices()[0].device_kind} ({jax.default_backend()}), "
          f"jax {jax.__version__}", flush=True)
    ds = myo.make_dataset(myo.small_config() if small else myo.default_config(), jax.random.PRNGKey(0))
    ts = normalise(ds.tasks, *stats(ds.tasks, np.arange(ds.tasks.n_tasks)))
    print("\n| workload | scaling | devices | size | time or rate | efficiency vs 1 device |")
    print("|---|---|---|---|---|---|")
    for kind, size_of in (("strong", lambda n: tasks), ("weak", lambda n: tpd * n)):
        base = None
        for n in devs:
            t = maml_epoch_s(ts, n, size_of(n), a.repeats)
            base = base or t
            eff = base / (n * t) if kind == "strong" else base / t
            print(f"| MAML outer epoch | {kind} | {n} | {size_of(n)} tasks | {t * 1e3:.1f} ms | {eff:.2f} |",
                  flush=True)
    for kind, size_of in (("strong", lambda n: envs), ("weak", lambda n: epd * n)):
        base = None
        for n in devs:
            r = ppo_steps_per_s(n, size_of(n), a.repeats)
            base = base or r
            print(f"| PPO (fes_reach) | {kind} | {n} | {size_of(n)} envs | {r:,.0f} steps/s | {r / (n * base):.2f} |",
                  flush=True)


if __name__ == "__main__":
    main()

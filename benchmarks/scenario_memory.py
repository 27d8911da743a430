"""Device memory and epoch time of one Fig. 5 scenario's two learners, as `exolab scenarios` runs them.

For MAML and for the standalone (pooled) model with each CNN convolution implementation, compiles the
seed-vmapped outer epoch that `learners.meta_train.train` runs and prints XLA's memory analysis of the
compiled program (temporaries, arguments, outputs; on a GPU the temporaries include convolution scratch)
with its compile time and the mean wall time of `--epochs` epochs.

    python benchmarks/scenario_memory.py                  # this CPU, the small dataset
    python benchmarks/scenario_memory.py --full           # the study's dataset (on a GPU)
"""

from __future__ import annotations

import argparse
import time

import jax

from exolab.scenarios import scenario_setup
from learners.maml import MAMLConfig
from learners.meta_train import seed_step
from learners.networks.decoders import CONV_IMPLS, DECODERS
from tasks import myo


def measure(learner, ts, pools, norm, keys, params0, epochs: int) -> dict:
    """compile s, memory analysis (GiB) and mean epoch ms of `learner`'s seed-vmapped outer epoch."""
    state = jax.vmap(learner.init)(params0)
    args = (ts, pools["train_tasks"], pools["train_shots"], keys, norm)
    t = time.perf_counter()
    compiled = seed_step(learner).lower(state, *args).compile()
    compile_s = time.perf_counter() - t
    m = compiled.memory_analysis()
    state, _ = jax.block_until_ready(compiled(state, *args))  # first run: allocations, autotuned kernels
    t = time.perf_counter()
    for e in range(epochs):
        state, metrics = compiled(state, ts, pools["train_tasks"], pools["train_shots"],
                                  jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, e), norm)
    jax.block_until_ready(metrics)
    gib = 2.0**-30
    return {"compile_s": compile_s, "temp_gib": m.temp_size_in_bytes * gib, "args_gib": m.argument_size_in_bytes * gib,
            "out_gib": m.output_size_in_bytes * gib, "epoch_ms": (time.perf_counter() - t) / epochs * 1e3}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--full", action="store_true", help="the study's dataset (default: the small config)")
    p.add_argument("--scenario", default="new_users", choices=myo.SCENARIOS)
    p.add_argument("--decoder", default="attention_cnn_lstm", choices=DECODERS)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--epochs", type=int, default=20, help="epochs timed per learner (after a first, untimed one)")
    p.add_argument("--conv", default=",".join(CONV_IMPLS),
                   help="comma-separated CNN implementations tried for the standalone model (default: all)")
    a = p.parse_args()
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
    t = time.perf_counter()
    ds = myo.make_dataset(myo.default_config() if a.full else myo.small_config(), jax.random.PRNGKey(0))
    print(f"dataset: {ds.tasks.signals.shape} ({time.perf_counter() - t:.0f} s); scenario {a.scenario}, "
          f"{a.decoder}, {a.seeds} seeds, the study's MAML settings", flush=True)
    print("\n| learner | compile s | temp GiB | args GiB | out GiB | epoch ms |\n|---|---|---|---|---|---|")
    mc = MAMLConfig()
    key = jax.random.PRNGKey(0)
    variants = [("maml", None)] + [("standalone", c) for c in a.conv.split(",")]
    for name, conv in variants:
        ts, pools, norm, keys, params0, learners = scenario_setup(ds, a.scenario, a.decoder, mc, a.seeds, key,
                                                                  standalone_conv=conv)
        r = measure(learners[name], ts, pools, norm, keys, params0, a.epochs)
        label = name if conv is None else f"{name}, conv {conv}"
        print(f"| {label} | {r['compile_s']:.1f} | {r['temp_gib']:.2f} | {r['args_gib']:.2f} | {r['out_gib']:.2f} | "
              f"{r['epoch_ms']:.1f} |", flush=True)


if __name__ == "__main__":
    main()

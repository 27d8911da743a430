"""Gait-phase classifications per second: one live stream (the device's loop) and batched.

Single stream: per new sample, shift it into a 40-sample buffer of the 8 features, rescale to [-1, 1], run the
jitted LSTM (54 units) on the (1, 40, 8) window and read back the class — end to end on the host, as the
stimulator's parent node would; the thesis's embedded board managed ~74 classifications per second. Batched:
the jitted forward pass alone on (B, 40, 8) windows (e.g. many recordings scored at once, or a GPU). The
LSTM carries untrained parameters: the cost does not depend on their values.

    taskset -c 0 python benchmarks/gait_throughput.py          # one CPU core
    python benchmarks/gait_throughput.py --batches 1,256,4096  # e.g. on a GPU via the device tool
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from learners.networks.gait_lstm import GaitLSTM
from tasks import gait, gait_synth

THESIS_PER_S = 74.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=54)
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--samples", type=int, default=2000, help="stream length for the single-stream figure")
    ap.add_argument("--batches", default="1,64,1024", help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()

    dev = jax.devices()[0]
    print(f"backend {jax.default_backend()} ({dev.device_kind}), {len(os.sched_getaffinity(0))} CPU core(s) "
          f"available, LSTM {args.units} units, window {args.window}")
    model = GaitLSTM(args.units)
    params = model.init(jax.random.PRNGKey(0), jnp.zeros((1, args.window, 8)))["params"]
    classify = jax.jit(lambda p, x: jnp.argmax(model.apply({"params": p}, x), -1))

    rec = gait_synth.walk(0, 0, args.samples / 100.0 + 1, 0.5)
    feats = gait.features(rec.acc)[: args.samples]
    scaler = gait.Rescaler.fit(feats)
    buf = np.zeros((1, args.window, 8), np.float32)
    classify(params, buf).block_until_ready()
    t0 = time.perf_counter()
    for f in feats:
        buf[0, :-1] = buf[0, 1:]
        buf[0, -1] = scaler(f)
        int(classify(params, buf)[0])
    per_s = len(feats) / (time.perf_counter() - t0)
    print(f"single stream: {per_s:,.0f} classifications/s ({1e3 / per_s:.3f} ms each), "
          f"{per_s / THESIS_PER_S:.0f}× the thesis's embedded board (~{THESIS_PER_S:.0f}/s)")

    print("| batch | ms per batch | classifications/s |")
    print("|---|---|---|")
    for b in [int(v) for v in args.batches.split(",") if v]:
        x = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (b, args.window, 8)), jnp.float32)
        classify(params, x).block_until_ready()
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            classify(params, x).block_until_ready()
            times.append(time.perf_counter() - t0)
        ms = 1e3 * float(np.median(times))
        print(f"| {b} | {ms:.3f} | {b / ms * 1e3:,.0f} |")


if __name__ == "__main__":
    main()

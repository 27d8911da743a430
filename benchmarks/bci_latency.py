"""Processing + inference time per 6 s EEG window (the command loop's cost per decision), and batched.

Single window: band-pass + notch (scipy, per window) → standardise → the decoder's jitted forward pass on one
(22, 1500) window, timed end to end on the host; the study reports ~200 ms per window. Batched: the jitted
forward pass alone on (B, 22, 1500) windows (the filters stay on the host CPU). Decoders carry untrained
parameters: the cost does not depend on their values.

    taskset -c 0 python benchmarks/bci_latency.py          # one CPU core, as the study measured
    python benchmarks/bci_latency.py --batches 1,64,512    # e.g. on a GPU via the device tool
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from learners.networks.eeg_decoders import NAMES, make_decoder
from tasks import eeg_preprocess as PP
from tasks.eeg import adjacency


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--decoders", default=",".join(NAMES))
    p.add_argument("--batches", default="1,16,64", help="comma-separated batch sizes for the batched figure")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--samples", type=int, default=1500, help="window length (1500 = 6 s at 250 Hz)")
    a = p.parse_args()
    cores = len(os.sched_getaffinity(0))
    print(f"backend {jax.default_backend()} ({jax.devices()[0].device_kind}), {cores} CPU core(s) available")
    rng = np.random.default_rng(0)
    raw = rng.normal(0, 10, (22, a.samples)).astype(np.float32)
    mean, std = np.zeros(22, np.float32), np.ones(22, np.float32)
    t = time.perf_counter()
    for _ in range(a.repeats):
        PP.filter_trials(raw)
    filt_ms = 1e3 * (time.perf_counter() - t) / a.repeats
    print(f"filtering one window: {filt_ms:.2f} ms")
    print("| decoder | params | window: filter + standardise + inference (ms) | " +
          " | ".join(f"batch {b}: ms/batch (windows/s)" for b in a.batches.split(",")) + " |")
    print("|---|---|---|" + "---|" * len(a.batches.split(",")))
    for name in a.decoders.split(","):
        model = make_decoder(name, adjacency=adjacency())
        v = model.init(jax.random.PRNGKey(0), jnp.zeros((1, 22, a.samples)), train=False)
        fwd = jax.jit(lambda v, x: jax.nn.softmax(model.apply(v, x, train=False), -1))  # noqa: B023

        def one(window):
            x = (PP.filter_trials(window) - mean[:, None]) / std[:, None]
            return int(np.asarray(fwd(v, jnp.asarray(x[None]))).argmax())  # noqa: B023

        one(raw)
        t = time.perf_counter()
        for _ in range(a.repeats):
            one(raw)
        single_ms = 1e3 * (time.perf_counter() - t) / a.repeats
        cells = []
        for b in (int(s) for s in a.batches.split(",")):
            xb = jnp.asarray(rng.normal(0, 1, (b, 22, a.samples)), jnp.float32)
            jax.block_until_ready(fwd(v, xb))
            t = time.perf_counter()
            for _ in range(a.repeats):
                out = fwd(v, xb)
            jax.block_until_ready(out)
            ms = 1e3 * (time.perf_counter() - t) / a.repeats
            cells.append(f"{ms:.2f} ({b / ms * 1e3:,.0f})")
        n = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(v["params"]))
        print(f"| {name} | {n:,} | {single_ms:.2f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

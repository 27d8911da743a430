"""Single-window inference latency of each decoder (jitted), and batched throughput.

The study needs one prediction per 16 ms stride and < 10 ms inference. Run
with one CPU core for the study's setting:

    taskset -c 0 python benchmarks/decoder_latency.py
    python benchmarks/decoder_latency.py --batch 4096        # on a GPU
    python benchmarks/decoder_latency.py --lstm fused,flax   # the recurrent decoders' two LSTM implementations
    python benchmarks/decoder_latency.py --conv xla,patches  # the CNN encoder's two convolution implementations

Window: 250 ms at the EMG rate (481 samples) × 21 fused channels; T future
samples of the 3 joint angles.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from learners.networks.decoders import (
    CONV_IMPLS,
    CONVOLUTIONAL,
    DECODERS,
    LSTM_IMPLS,
    RECURRENT,
    default_conv,
    make_decoder,
    make_inference_fn,
)


def _time(fn, x, repeats: int) -> np.ndarray:
    jax.block_until_ready(fn(x))
    jax.block_until_ready(fn(x))
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        out.append(time.perf_counter() - t0)
    return np.asarray(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--window", type=int, default=481)
    p.add_argument("--channels", type=int, default=21)
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--batch", type=int, default=256, help="windows per call for the throughput figure")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--lstm", default="fused", help=f"comma-separated LSTM implementations of the recurrent decoders "
                   f"({', '.join(LSTM_IMPLS)}; the same function)")
    p.add_argument("--conv", default=None, help=f"comma-separated CNN encoder implementations ({', '.join(CONV_IMPLS)};"
                   " the same function; default: the backend's default_conv())")
    args = p.parse_args()
    dev = jax.devices()[0]
    print(f"device: {dev.platform} {dev.device_kind} | jax {jax.__version__} | window {args.window}×{args.channels}")
    print(f"{'decoder':36s} {'params':>8s} {'latency p50 ms':>15s} {'p95 ms':>8s} {'batch':>6s} {'windows/s':>12s}")
    x1 = jnp.zeros((args.window, args.channels), jnp.float32)
    xb = jnp.zeros((args.batch, args.window, args.channels), jnp.float32)
    convs = args.conv.split(",") if args.conv else [default_conv()]
    variants = [(n, m, c) for n in DECODERS for m in (args.lstm.split(",") if n in RECURRENT else ["—"])
                for c in (convs if n in CONVOLUTIONAL else ["—"])]
    for name, lstm, conv in variants:
        hp = ({} if lstm == "—" else {"lstm": lstm}) | ({} if conv == "—" else {"conv": conv})
        dec = make_decoder(name, horizon=args.horizon, out_dim=3, **hp)
        params = dec.init(jax.random.PRNGKey(0), x1)
        f = make_inference_fn(dec)(params)
        single = _time(jax.jit(f), x1, args.repeats)
        batched = _time(jax.jit(jax.vmap(f)), xb, max(5, args.repeats // 10))
        n = sum(v.size for v in jax.tree.leaves(params))
        extra = [v for v in (lstm, conv) if v != "—"]
        label = f"{name} ({', '.join(extra)})" if extra else name
        print(f"{label:36s} {n:8d} {1e3 * np.median(single):15.3f} {1e3 * np.percentile(single, 95):8.3f} "
              f"{args.batch:6d} {args.batch / np.median(batched):12,.0f}", flush=True)


if __name__ == "__main__":
    main()

"""Robustness of each decoder to dropped sensor channels (the study's claim for attention).

Trains every decoder on repetitions 1–4 of all users of the small simulated
dataset, then evaluates the query MSE on repetition 5 with no channel, each
single EMG channel, and random pairs of EMG channels zeroed (zero is the
training mean after z-scoring). Prints the MSE and its ratio to the intact
input per decoder; no threshold is asserted.

    python benchmarks/dropped_channels.py [--steps 800]
"""

from __future__ import annotations

import argparse
import sys

import jax
import numpy as np

sys.path.insert(0, "tests")
from myo_gap import evaluate, train_decoder  # noqa: E402

from learners.networks.decoders import DECODERS  # noqa: E402
from tasks import myo  # noqa: E402
from tasks.taskset import normalise, stats  # noqa: E402


def _mask(chans) -> np.ndarray:
    mask = np.ones(21, np.float32)
    mask[list(chans)] = 0.0
    return mask


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--pairs", type=int, default=6, help="random EMG channel pairs to drop")
    args = p.parse_args()
    ds = myo.make_dataset(myo.small_config(), jax.random.PRNGKey(0))
    tasks = np.arange(ds.tasks.n_tasks)
    ts = normalise(ds.tasks, *stats(ds.tasks, tasks, np.arange(4)))
    rng = np.random.default_rng(0)
    pairs = [rng.choice(9, 2, replace=False) for _ in range(args.pairs)]
    print(f"{'decoder':20s} {'intact MSE':>11s} {'1 EMG dropped':>14s} {'ratio':>6s} "
          f"{'2 EMG dropped':>14s} {'ratio':>6s}")
    for name in DECODERS:
        dec, params = train_decoder(ts, name, tasks, np.arange(4), args.steps, 0)
        key = jax.random.PRNGKey(7)
        intact = evaluate(ts, dec, params, tasks, [4], key)

        one = np.mean([evaluate(ts, dec, params, tasks, [4], key, _mask([c])) for c in range(9)])
        two = np.mean([evaluate(ts, dec, params, tasks, [4], key, _mask(pr)) for pr in pairs])
        print(f"{name:20s} {intact:11.5f} {one:14.5f} {one / intact:6.2f} {two:14.5f} {two / intact:6.2f}", flush=True)


if __name__ == "__main__":
    main()

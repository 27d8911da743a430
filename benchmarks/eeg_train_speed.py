"""Seconds per training epoch of the EEG decoders: folds vmapped or one after another, minibatches scanned or
dispatched one by one.

Within-subject protocol on the synthetic generator (one fold per subject, ~210 training trials each,
minibatch 64, 6 s windows), `learners.eeg_train.fit` without checkpoints: a 1-epoch run to compile, then
(time of a (1 + E)-epoch run − time of a 1-epoch run) / E with compilation cached.
Also times one jitted minibatch step alone (the folds of the mode, block_until_ready, median of 20), so the
epoch's compute is told apart from its host-side overhead. Tells which `fold_mode` and `epoch_mode` to use
on a device.

    python benchmarks/eeg_train_speed.py --subjects 9 --epochs 4          # e.g. on a GPU via the device tool
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from exolab import bci
from learners import eeg_train as ET
from tasks import eeg as EEG
from tasks import eeg_preprocess as PP
from tasks import eeg_splits as SP


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=3)
    ap.add_argument("--decoders", default="eegnet,astgcn,cnn_lstm")
    ap.add_argument("--modes", default="vmap/scan,vmap/host,loop/host",
                    help="fold_mode/epoch_mode pairs (fold_mode vmap|loop, epoch_mode scan|host)")
    ap.add_argument("--epochs", type=int, default=3)
    args = ap.parse_args()
    print(f"backend {jax.default_backend()} ({jax.devices()[0].device_kind}), {args.subjects} within-subject folds")
    t, _ = bci.load_trials(bci.BCIJob(subjects=args.subjects, protocols=("within",)))
    x = PP.filter_trials(t.x)
    st = SP.stack(bci.folds_for("within", t, 0), 64)
    print("| decoder | fold/epoch mode | first epoch (s, incl. compile) | later epochs (s/epoch) | steps/epoch × folds "
          "| one step (ms) |")
    print("|---|---|---|---|---|---|")
    for name in args.decoders.split(","):
        for modes in args.modes.split(","):
            mode, epoch_mode = modes.split("/")
            times = []
            for epochs in (1, 1, 1 + args.epochs):  # compile; then 1 vs 1 + E epochs with compilation cached
                cfg = ET.TrainConfig(epochs=epochs, batch=64)
                t0 = time.perf_counter()
                ET.fit(name, x, t.y, st, cfg, jax.random.PRNGKey(0), fold_mode=mode, epoch_mode=epoch_mode,
                       progress=False, adjacency=EEG.adjacency())
                times.append(time.perf_counter() - t0)
            per = (times[2] - times[1]) / args.epochs
            k = st["train"].shape[0] if mode == "vmap" else 1
            steps, step_ms = _step_ms(name, x, t.y, st, k)
            calls = steps * (1 if mode == "vmap" else st["train"].shape[0])
            print(f"| {name} | {modes} | {times[0]:.1f} | {per:.3f} | {calls} | {step_ms:.2f} |", flush=True)


def _step_ms(name, x, y, st, k):
    """(minibatch steps per fold-epoch, median ms of one jitted train step over the first k folds)."""
    cfg = ET.TrainConfig(epochs=1, batch=64)
    steps = st["train"].shape[1] // cfg.batch
    init, train_step, _, _ = ET._make_fns(name, cfg, 4, steps, adjacency=EEG.adjacency())
    x, y = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.int32)
    mean, std = (jnp.asarray(a[:k]) for a in ET.fold_statistics(np.asarray(x), st))
    state = jax.vmap(init, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), k), x[0])
    bi = jnp.asarray(st["train"][:k, :cfg.batch])
    bm = jnp.asarray(st["train_mask"][:k, :cfg.batch], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(1), k)
    times = []
    for _ in range(23):
        t0 = time.perf_counter()
        state, loss, _ = train_step(state, x, y, bi, bm, mean, std, keys)
        jax.block_until_ready(loss)
        times.append(time.perf_counter() - t0)
    return steps, 1e3 * float(np.median(times[3:]))


if __name__ == "__main__":
    main()

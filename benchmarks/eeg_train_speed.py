"""Seconds per training epoch of the EEG decoders, folds vmapped into one program vs one after another.

Within-subject protocol on the synthetic generator (one fold per subject, ~210 training trials each,
minibatch 64, 6 s windows), `learners.eeg_train.fit` without checkpoints: a 1-epoch run to compile, then
(time of a (1 + E)-epoch run − time of a 1-epoch run) / E with compilation cached.
Tells which `fold_mode` to use on a device.

    python benchmarks/eeg_train_speed.py --subjects 9 --epochs 4          # e.g. on a GPU via the device tool
"""

from __future__ import annotations

import argparse
import time

import jax

from exolab import bci
from learners import eeg_train as ET
from tasks import eeg_preprocess as PP
from tasks import eeg_splits as SP


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=3)
    ap.add_argument("--decoders", default="eegnet,astgcn,cnn_lstm")
    ap.add_argument("--modes", default="vmap,loop")
    ap.add_argument("--epochs", type=int, default=3)
    args = ap.parse_args()
    print(f"backend {jax.default_backend()} ({jax.devices()[0].device_kind}), {args.subjects} within-subject folds")
    t = bci.load_trials(bci.BCIJob(subjects=args.subjects, protocols=("within",)), progress=False)
    x = PP.filter_trials(t.x)
    st = SP.stack(bci.folds_for("within", t, 0), 64)
    print("| decoder | fold_mode | first epoch (s, incl. compile) | later epochs (s/epoch) |")
    print("|---|---|---|---|")
    for name in args.decoders.split(","):
        for mode in args.modes.split(","):
            times = []
            for epochs in (1, 1, 1 + args.epochs):  # compile; then 1 vs 1 + E epochs with compilation cached
                cfg = ET.TrainConfig(epochs=epochs, batch=64)
                t0 = time.perf_counter()
                ET.fit(name, x, t.y, st, cfg, jax.random.PRNGKey(0), fold_mode=mode, progress=False)
                times.append(time.perf_counter() - t0)
            per = (times[2] - times[1]) / args.epochs
            print(f"| {name} | {mode} | {times[0]:.1f} | {per:.3f} |", flush=True)


if __name__ == "__main__":
    main()

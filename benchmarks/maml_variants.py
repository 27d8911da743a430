"""Which of MAML's adaptation options (issue 38) move the S1 query loss: a short measurement.

The main job's protocol (`exolab personalize` on the small simulated dataset: meta-train on 6 users' unloaded
movements, adapt to the 2 unseen users' loaded movements from one repetition; the attention CNN-LSTM predicting
the correction to the encoders' extrapolation), for a few epochs per variant, 1 seed. Prints, per variant, the
test query MSE before and after adaptation at the final epoch (never the best along the way), their ratio, the
training query loss, the stability criterion (`learners.meta_train.stability`), the mean learned inner rate and
the wall time. No threshold is asserted.

    python benchmarks/maml_variants.py [--epochs 40] [--variants study,meta_sgd,...] [--decoder attention]

Compiling dominates a short run on a CPU (each variant is its own second-order program); JAX's persistent
cache (`JAX_COMPILATION_CACHE_DIR=...`) saves the host loop's second compile of the same program.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from exolab.personalize import DECODER_ALIASES, PersonalizeConfig, build_data, decoder_prior, seeded
from learners.maml import decoder_predict, make_maml
from learners.meta_train import make_evaluator, stability, train, training_curve
from learners.networks.decoders import make_decoder
from tasks.taskset import stats


def variants(epochs: int, rates_lr: float) -> dict[str, dict]:
    """MAMLConfig overrides of each variant (the study's inner loop, 2 SGD steps at 3e-4, unless changed)."""
    return {
        "study": {},
        "meta_sgd": dict(inner_lr_mode="per_param", rates_outer_lr=rates_lr),
        "lslr": dict(inner_lr_mode="per_layer_step", rates_outer_lr=rates_lr),
        "fixed 1e-2": dict(inner_lr=1e-2),
        "msl": dict(multi_step_loss=True, msl_epochs=max(1, epochs // 2)),
        "first_order_until": dict(first_order_until=epochs // 2),
        "anil": dict(adapt_only="head"),
        "outer_clip": dict(outer_clip=0.1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--records", type=int, default=4, help="history records (evaluations) along the run")
    p.add_argument("--variants", default=None, help="comma-separated subset of the variants")
    p.add_argument("--decoder", default="attention")
    p.add_argument("--rates-lr", type=float, default=0.2, help="Adam's rate for the learned inner rates' logs")
    args = p.parse_args()
    every = max(1, args.epochs // args.records)
    todo = variants(args.epochs, args.rates_lr)
    if args.variants:
        todo = {k: todo[k] for k in args.variants.split(",")}
    key = jax.random.PRNGKey(0)
    cfg = PersonalizeConfig(small_data=True)
    ts, split, meta = build_data(cfg, key)
    st = stats(ts, split["train_tasks"], split["train_shots"])
    norm, pools = seeded(st, 1), seeded(split, 1)
    residual, prior = decoder_prior(cfg.prior, ts, split, st, meta["kinematic_channels"], jax.random.fold_in(key, 4))
    dec = make_decoder(DECODER_ALIASES.get(args.decoder, args.decoder), ts.horizon // ts.target_stride,
                       ts.targets.shape[-1], residual=residual, prior=prior)
    keys = jax.random.split(jax.random.fold_in(key, 1), 1)
    params0 = dec.init_seeds(keys, np.zeros((ts.window, ts.signals.shape[-1]), np.float32))
    base = dataclasses.replace(cfg.maml, epochs=args.epochs, eval_every=every)
    print(f"{meta['source']}, small dataset; {dec.name}; {len(split['test_tasks'])} test tasks; {args.epochs} epochs, "
          f"1 seed, {jax.devices()[0].device_kind}; query MSE in z-scored units², at the final epoch")
    print(f"{'variant':18s} {'before':>10s} {'after':>10s} {'after/before':>12s} {'train query':>11s} "
          f"{'stable (end/min)':>16s} {'inner lr':>9s} {'s':>6s}")
    for name, over in todo.items():
        mc = dataclasses.replace(base, **over)
        maml = make_maml(mc, decoder_predict(dec))
        ev = make_evaluator(maml, ts, pools, norm, jax.random.fold_in(key, 2), meta["targets_in_rad"])
        t = time.perf_counter()
        _, h = train(maml, params0, ts, pools, norm, keys, epochs=mc.epochs, eval_every=mc.eval_every, evaluate=ev)
        s = stability(training_curve(h))
        last = h[-1]
        before, after = last["test/before"][0], last["test/after"][0]
        lr = last.get("inner/lr_mean", [mc.inner_lr])[0]
        stable = f"{s['stable']} ({s['ratio'][0]:.2f})"
        print(f"{name:18s} {before:10.4g} {after:10.4g} {after / before:12.4f} {last['train/query_loss'][0]:11.4g} "
              f"{stable:>16s} {lr:9.2e} {time.perf_counter() - t:6.0f}", flush=True)


if __name__ == "__main__":
    main()

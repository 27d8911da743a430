"""Do the recurrent decoders lose accuracy when their LSTMs scan the window decimated (`decimate`)?

MAML-trains each recurrent decoder at every decimation factor with the same seeds (the same initial parameters:
the tree does not depend on the factor, and the same episodes), on the S1 split of `exolab personalize` (new
users, new movements; the decoders predict the correction to the tuned encoder extrapolation, `--prior auto`),
and scores the final meta-parameters after adaptation on the unseen users' query windows, beside the kinematic
baselines (`learners.kinematic_baselines.score_all`) on the same windows. Prints a Markdown table and writes
`results.json` and `table.md` (with this command) under `--out`.

    python benchmarks/decimation_losses.py --out results/decimation_cpu      # small dataset, this CPU
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import jax
import numpy as np
import scipy.stats

from exolab import personalize
from learners.kinematic_baselines import score_all
from learners.maml import MAMLConfig, decoder_predict, make_maml
from learners.meta_train import make_evaluator, train
from learners.networks.decoders import make_decoder
from tasks.taskset import stats

ALIASES = {"ibpa": "parallel_cnn_lstm", "attention": "attention_cnn_lstm"}


def _mean_sd(v) -> str:
    v = np.asarray(v, float)
    return f"{v.mean():.3e} ± {v.std(ddof=1) if v.size > 1 else 0.0:.1e}"


def _progress(label: str, t0: float):
    def show(epoch, epochs, record):
        if epoch % max(1, epochs // 10) == 0:
            print(f"  {label}: epoch {epoch}/{epochs}, {time.perf_counter() - t0:.0f} s", flush=True)

    return show


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--decoders", default="bilstm,cnn_bilstm,ibpa")
    p.add_argument("--decimate", default="1,10", help="comma-separated factors; the first is the reference")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--n-way", type=int, default=6, help="tasks per outer epoch")
    p.add_argument("--windows", type=int, default=4, help="windows per support/query repetition in training")
    p.add_argument("--eval-windows", type=int, default=16, help="windows per repetition in the final evaluation")
    p.add_argument("--full-data", action="store_true", help="the main job's dataset (default: the small one)")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results/decimation_cpu"))
    a = p.parse_args()
    factors = [int(f) for f in a.decimate.split(",")]
    key = jax.random.PRNGKey(0)
    mc = MAMLConfig(epochs=a.epochs, eval_every=a.epochs, n_way=a.n_way, windows_per_shot=a.windows,
                    eval_windows_per_shot=a.eval_windows)
    cfg = dataclasses.replace(personalize.default_config(), small_data=not a.full_data, seeds=a.seeds, maml=mc)
    print(f"device: {jax.devices()[0].device_kind}, jax {jax.__version__}; {a.seeds} seeds, {a.epochs} epochs, "
          f"{a.n_way}-way {mc.k_shot}-shot, {a.windows} windows per repetition", flush=True)
    ts, split, meta = personalize.build_data(cfg, key, log=print)
    st = stats(ts, split["train_tasks"], split["train_shots"])
    S = a.seeds
    norm, pools = personalize.seeded(st, S), personalize.seeded(split, S)
    kin = meta["kinematic_channels"]
    residual, prior = personalize.decoder_prior(cfg.prior, ts, split, st, kin, jax.random.fold_in(key, 4))
    example = np.zeros((ts.window, ts.signals.shape[-1]), np.float32)
    keys = jax.random.split(jax.random.fold_in(key, 1), S)  # as exolab personalize's
    rows, runs = [], {}
    for name in a.decoders.split(","):
        name = ALIASES.get(name, name)
        for f in factors:
            dec = make_decoder(name, ts.horizon // ts.target_stride, ts.targets.shape[-1], residual=residual,
                               prior=prior, decimate=f)
            maml = make_maml(mc, decoder_predict(dec))
            ev = make_evaluator(maml, ts, pools, norm, jax.random.fold_in(key, 2), meta["targets_in_rad"])
            t = time.perf_counter()
            _, hist = train(maml, dec.init_seeds(keys, example), ts, pools, norm, keys, epochs=a.epochs,
                            eval_every=a.epochs, evaluate=ev, progress=_progress(f"{name} decimate {f}", t),
                            chunk=max(1, a.epochs // 10))
            wall = time.perf_counter() - t
            last = hist[-1]
            runs[(name, f)] = last
            rows.append({"predictor": name, "decimate": f, "mse": last["test/after"],
                         "rmse_deg": last["test/after_rmse_deg"], "per_task": last["test/after_per_task"],
                         "before_mse": last["test/before"], "wall_s": wall, "network": dec.describe()})
            print(f"{name} decimate {f}: query MSE {_mean_sd(last['test/after'])}, "
                  f"{_mean_sd(last['test/after_rmse_deg'])} deg, {wall:.0f} s", flush=True)
    base = score_all(ts, pools, norm, key, kin, split["train_tasks"], split["train_shots"], st, k_shot=mc.k_shot,
                     windows_per_shot=mc.eval_windows_per_shot)
    for kind, r in base.items():
        rows.append({"predictor": kind, "decimate": None, "mse": r["test/after"], "rmse_deg": r["test/after_rmse_deg"],
                     "per_task": r["test/after_per_task"], "fit_samples": r["fit_samples"]})

    ref = factors[0]
    lines = [f"`{' '.join(['python', *sys.argv])}`, {jax.devices()[0].device_kind}, jax {jax.__version__}, "
             f"{time.strftime('%Y-%m-%d')}; {S} seeds (mean ± SD over seeds), {a.epochs} outer epochs, "
             f"{a.n_way}-way {mc.k_shot}-shot × {a.windows} windows, test = {len(split['test_tasks'])} tasks of "
             f"the unseen users ({meta['scenario']}), {a.eval_windows} windows per query repetition, targets "
             f"{meta['horizon_ms']:.1f} ms ahead. Δ: the factor's per-seed MSE minus decimate {ref}'s with the same "
             f"seed (paired t over seeds; Wilcoxon over the test tasks' seed-mean losses).", "",
             "| predictor | decimate | query MSE after adaptation (z-scored²) | RMSE (deg) | Δ MSE vs decimate "
             f"{ref} (mean ± SD over seeds) | paired t p | Wilcoxon p (tasks) | wall s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d, f = r["predictor"], r["decimate"]
        delta = tp = wp = ""
        if f is not None and f != ref:
            x, y = np.asarray(r["mse"]), np.asarray(runs[(d, ref)]["test/after"])
            delta = _mean_sd(x - y)
            tp = f"{scipy.stats.ttest_rel(x, y).pvalue:.2f}" if S > 1 else ""
            xt = np.asarray(r["per_task"]).mean(0)
            yt = np.asarray(runs[(d, ref)]["test/after_per_task"]).mean(0)
            wp = f"{scipy.stats.wilcoxon(xt, yt).pvalue:.3f}"
            r |= {"delta_mse": (x - y).tolist(), "paired_t_p": tp, "wilcoxon_p": wp}
        label = d if f is not None else f"{d} (fit {r['fit_samples']} samples)"
        lines.append(f"| {label} | {f if f is not None else '—'} | {_mean_sd(r['mse'])} | {_mean_sd(r['rmse_deg'])} | "
                     f"{delta} | {tp} | {wp} | {r.get('wall_s', float('nan')):.0f} |")
    table = "\n".join(lines)
    print("\n" + table)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "table.md").write_text(table + "\n")
    (a.out / "results.json").write_text(json.dumps({"command": " ".join(sys.argv), "meta": meta, "rows": rows,
                                                    "maml": dataclasses.asdict(mc), "seeds": S}, indent=1) + "\n")
    print(f"\nwrote {a.out / 'table.md'}, {a.out / 'results.json'}")


if __name__ == "__main__":
    main()

"""`exolab scenarios`: the study's four adaptation scenarios, MAML against the standalone model (its Fig. 5).

For each scenario (new repetitions, new movements, new users, new users with new movements) every seed s
gets its own split (`scenario_split(..., seed=s)`), its own normalisation statistics and its own
initialisation, and all seeds run as one vmapped program. Writes fig5.png (train and test loss curves,
mean ± SD over seeds, with the study's "loss > 2 is a failure" line), table.md and results.json: final
test loss of MAML (after adaptation) and of the standalone pooled model, mean ± SD, a paired t-test over
seeds (standalone vs MAML), and the number of failed adaptations.
"""

from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from learners.export import atomic_write
from learners.maml import MAMLConfig, decoder_predict, make_maml
from learners.meta_train import make_evaluator, train
from learners.networks.decoders import make_decoder
from learners.pooled import make_pooled
from tasks import myo
from tasks.taskset import stats

FAILURE_LOSS = 2.0


def _stack(trees):
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *trees)


def run_scenario(ds, scenario: str, decoder: str, mc: MAMLConfig, seeds: int, key, progress=None) -> dict:
    splits = [myo.scenario_split(ds, scenario, seed=s) for s in range(seeds)]
    pools = _stack(splits)
    norm = _stack([stats(ds.tasks, sp["train_tasks"], sp["train_shots"]) for sp in splits])
    ts = ds.tasks
    dec = make_decoder(decoder, ts.horizon // ts.target_stride, ts.targets.shape[-1])
    keys = jax.random.split(jax.random.fold_in(key, 1), seeds)
    example = np.zeros((ts.window, ts.signals.shape[-1]), np.float32)
    params0 = jax.vmap(lambda k: dec.init(k, example))(keys)
    maml = make_maml(mc, decoder_predict(dec))
    ev = make_evaluator(maml, ts, pools, norm, jax.random.fold_in(key, 2))
    out = {}
    for name, learner in (("maml", maml), ("standalone", make_pooled(mc, decoder_predict(dec)))):
        _, out[name] = train(learner, params0, ts, pools, norm, keys, epochs=mc.epochs, eval_every=mc.eval_every,
                             evaluate=ev, progress=progress)
    maml_final = np.asarray(out["maml"][-1]["test/after"])
    alone = np.asarray(out["standalone"][-1]["test/before"])
    t = scipy.stats.ttest_rel(alone, maml_final) if seeds > 1 else None
    return {"histories": out, "maml": maml_final.tolist(), "standalone": alone.tolist(),
            "pooled_finetuned": out["standalone"][-1]["test/after"],
            "maml_rmse_deg": out["maml"][-1]["test/after_rmse_deg"],
            "standalone_rmse_deg": out["standalone"][-1]["test/before_rmse_deg"],
            "t": None if t is None else float(t.statistic), "p": None if t is None else float(t.pvalue),
            "maml_failures": int((maml_final > FAILURE_LOSS).sum()),
            "standalone_failures": int((alone > FAILURE_LOSS).sum())}


def _ms(v) -> str:
    a = np.asarray(v, float)
    return f"{a.mean():.4f} ± {a.std():.4f}"


def write_outputs(out: pathlib.Path, results: dict, seeds: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = ["| scenario | MAML after adaptation | standalone | pooled + fine-tune | MAML RMSE (deg) | "
            "standalone RMSE (deg) | paired t (p) | failures MAML / standalone |", "|---|---|---|---|---|---|---|---|"]
    for sc, r in results.items():
        tp = "n/a (1 seed)" if r["t"] is None else f"{r['t']:.2f} ({r['p']:.3g})"
        rows.append(f"| {sc} | {_ms(r['maml'])} | {_ms(r['standalone'])} | {_ms(r['pooled_finetuned'])} | "
                    f"{_ms(r['maml_rmse_deg'])} | {_ms(r['standalone_rmse_deg'])} | {tp} | "
                    f"{r['maml_failures']} / {r['standalone_failures']} |")
    text = (f"Final test query MSE (z-scored joint angles², mean ± SD over {seeds} seeds, each its own split and "
            f"initialisation); a loss above {FAILURE_LOSS} counts as a failure.\n\n" + "\n".join(rows) + "\n")
    atomic_write(out / "table.md", text.encode())
    atomic_write(out / "results.json", (json.dumps(results) + "\n").encode())

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.6), squeeze=False)
    for ax, (sc, r) in zip(axes[0], results.items(), strict=True):
        for name, key, color, ls, label in (
                ("maml", "train/query_loss", "C0", ":", "MAML train"), ("maml", "test/after", "C0", "-", "MAML test"),
                ("standalone", "train/query_loss", "C1", ":", "standalone train"),
                ("standalone", "test/before", "C1", "-", "standalone test")):
            h = r["histories"][name]
            ep = [x["epoch"] for x in h]
            v = np.asarray([x[key] for x in h])
            ax.plot(ep, v.mean(1), ls, color=color, label=label)
            ax.fill_between(ep, v.mean(1) - v.std(1), v.mean(1) + v.std(1), color=color, alpha=0.15)
        ax.axhline(FAILURE_LOSS, color="r", lw=0.8, ls="--", label="failure (loss > 2)")
        ax.set_yscale("log")
        ax.set_title(sc.replace("_", " "))
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("query MSE (z-scored²)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig5.png", dpi=110)
    plt.close(fig)


def run(out: pathlib.Path, decoder: str, mc: MAMLConfig, seeds: int, small: bool, scenarios=myo.SCENARIOS,
        key=None, log=print, bar_factory=None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(0) if key is None else key
    ds = myo.make_dataset(myo.small_config() if small else myo.default_config(), key)
    results = {}
    for sc in scenarios:
        bar = bar_factory(sc, 2 * mc.epochs) if bar_factory else None
        offset = {"n": 0}

        def progress(e, n, r, bar=bar, offset=offset):
            if bar:
                bar.update(offset["n"] + e, r)
            if e == n:
                offset["n"] += n

        results[sc] = run_scenario(ds, sc, decoder, mc, seeds, key, progress)
        if bar:
            bar.close()
        log(f"{sc}: MAML {_ms(results[sc]['maml'])}, standalone {_ms(results[sc]['standalone'])}")
    write_outputs(out, results, seeds)
    log((out / "table.md").read_text())
    return results


"""`exolab scenarios`: the study's four adaptation scenarios, MAML against the standalone model (its Fig. 5).

For each scenario (new repetitions, new movements, new users, new users with new movements) every seed s
gets its own split (`scenario_split(..., seed=s)`), its own normalisation statistics and its own
initialisation, and all seeds run as one vmapped program. Writes fig5.png (train and test loss curves,
mean ± SD over seeds, with the study's "loss > 2 is a failure" line), table.md and results.json: final
test loss of MAML (after adaptation) and of the standalone pooled model, mean ± SD, a paired t-test over
seeds (standalone vs MAML), and the number of failed adaptations.

A 4000-epoch run is long: each learner of each scenario checkpoints every evaluation under
out/checkpoints/<scenario>/<learner> (orbax, atomic), a finished scenario's results are kept in
out/scenarios/<scenario>.json, and a rerun with the same settings resumes where it stopped: finished
scenarios are read back, an interrupted one continues from its newest checkpoint (same result as an
uninterrupted run). A rerun with other settings into the same folder is an error, not a silent mix.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from exolab.personalize import BASELINE_NAMES, DECODER_ALIASES, decoder_prior, paired
from exolab.progress import Progress, meta_progress
from learners.checkpoint import Checkpointer
from learners.export import atomic_write
from learners.kinematic_baselines import score_all
from learners.maml import MAMLConfig, decoder_predict, make_maml, outer_adam
from learners.meta_train import make_evaluator, stability, train, training_curve
from learners.networks.decoders import make_decoder, pooled_conv
from learners.pooled import make_pooled
from tasks import myo, myo_cache
from tasks.taskset import stats

FAILURE_LOSS = 2.0


def _stack(trees):
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *trees)


def scenario_setup(ds, scenario: str, decoder: str, mc: MAMLConfig, seeds: int, key,
                   standalone_conv: str | None = None, outer_decay: str = "constant", movement_split: str = "load",
                   kinematics_only: bool = True):
    """What the learners of a scenario train on: (ts, pools, norm, keys, params0, {"maml": .., "standalone": ..,
    "maml_kinematics": ..}).

    Every array but ts has a leading seed axis S; seed s gets `scenario_split(..., seed=s)`, that split's
    normalisation statistics, and its own initialisation. The standalone model's CNN uses `standalone_conv`
    (default: `pooled_conv(seeds)`); MAML's outer learning rate follows `outer_decay` (`outer_adam`);
    `movement_split` is new_movements' split ("load": unloaded → loaded, "random": a random 11:3 per seed).
    On the simulated data the decoders predict the correction to the better of constant-velocity and -acceleration
    extrapolation of the encoder channels on the first seed's training tasks (`personalize.decoder_prior`) and, with
    `kinematics_only`, a third learner is MAML on the same network with every channel but the encoders zeroed.
    """
    splits = [myo.scenario_split(ds, scenario, seed=s, movement_split=movement_split) for s in range(seeds)]
    pools = _stack(splits)
    norm = _stack([stats(ds.tasks, sp["train_tasks"], sp["train_shots"]) for sp in splits])
    ts = myo.scenario_tasks(ds, scenario)
    kin = kinematic_channels(ts)
    residual, prior = decoder_prior("auto", ts, splits[0], jax.tree.map(lambda a: np.asarray(a[0]), norm), kin,
                                    jax.random.fold_in(key, 4))
    dec = make_decoder(decoder, ts.horizon // ts.target_stride, ts.targets.shape[-1], residual=residual, prior=prior)
    keys = jax.random.split(jax.random.fold_in(key, 1), seeds)
    example = np.zeros((ts.window, ts.signals.shape[-1]), np.float32)
    params0 = dec.init_seeds(keys, example)
    standalone = dec.with_conv(standalone_conv or pooled_conv(seeds))
    predict = decoder_predict(dec)
    learners = {"maml": make_maml(mc, predict, outer_opt=outer_adam(mc, outer_decay)),
                "standalone": make_pooled(mc, decoder_predict(standalone))}
    if kin and kinematics_only:
        mask = jnp.zeros(ts.signals.shape[-1]).at[jnp.asarray(kin)].set(1.0)
        learners["maml_kinematics"] = make_maml(mc, lambda p, x: predict(p, x * mask),
                                                outer_opt=outer_adam(mc, outer_decay))
    return ts, pools, norm, keys, params0, learners


def kinematic_channels(ts) -> tuple[int, ...] | None:
    """The simulated dataset's encoder channels (its targets, measured), or None for data without them."""
    ch = tuple(myo.ENCODER_CHANNELS)
    if ts.signals.shape[-1] <= max(ch):
        return None
    same = np.asarray(ts.signals[:, :, :, list(ch)] == ts.targets).all()
    return ch if same else None


def _baselines(ts, kin, pools, norm, key, mc) -> dict:
    """Per-seed z-scored MSE and RMSE (deg) of the encoder extrapolations on the learners' query windows; fit
    lengths tuned on the first seed's training tasks."""
    if kin is None:
        return {}
    first = jax.tree.map(lambda a: np.asarray(a[0]), (pools["train_tasks"], pools["train_shots"], norm))
    r = score_all(ts, pools, norm, key, kin, *first, k_shot=mc.k_shot, windows_per_shot=mc.eval_windows_per_shot)
    return {name: {"mse": r[kind]["test/after"], "rmse_deg": r[kind]["test/after_rmse_deg"],
                   "fit_samples": r[kind]["fit_samples"]} for kind, name in BASELINE_NAMES.items()}


def run_scenario(ds, scenario: str, decoder: str, mc: MAMLConfig, seeds: int, key, progress=None,
                 checkpoints: pathlib.Path | None = None, description: dict | None = None,
                 outer_decay: str = "constant", movement_split: str = "load", kinematics_only: bool = True) -> dict:
    """MAML, the standalone model and (on the simulated data, with `kinematics_only`) MAML on the encoder channels
    only, on `scenario` with `seeds` seeds, beside the encoder extrapolations; with `checkpoints` (a folder) each
    learner checkpoints every evaluation and resumes from there (`description` identifies the run).
    progress(epoch, total, record_or_None) counts every learner's epochs: total = n_learners × mc.epochs."""
    ts, pools, norm, keys, params0, learners = scenario_setup(ds, scenario, decoder, mc, seeds, key,
                                                              outer_decay=outer_decay, movement_split=movement_split,
                                                              kinematics_only=kinematics_only)
    ev_key = jax.random.fold_in(key, 2)  # one test episode for every learner
    evs = {name: make_evaluator(learners[name], ts, pools, norm, ev_key) for name in learners if name != "standalone"}
    evs["standalone"] = evs["maml"]  # the standalone model is tested with MAML's fine-tuning
    out = {}
    n_learners = len(learners)
    for i, (name, learner) in enumerate(learners.items()):
        step = None if progress is None else (lambda e, n, r, i=i: progress(i * n + e, n_learners * n, r))
        ckpt = None if checkpoints is None else Checkpointer(checkpoints / scenario / name, every=mc.eval_every)
        try:
            _, out[name] = train(learner, params0, ts, pools, norm, keys, epochs=mc.epochs,
                                 eval_every=mc.eval_every, evaluate=evs[name], progress=step, checkpointer=ckpt,
                                 description=(description or {}) | {"scenario": scenario, "learner": name})
        finally:
            if ckpt is not None:
                ckpt.close()
    maml_final = np.asarray(out["maml"][-1]["test/after"])
    alone = np.asarray(out["standalone"][-1]["test/before"])
    t = scipy.stats.ttest_rel(alone, maml_final) if seeds > 1 else None
    return {"histories": out, "maml": maml_final.tolist(), "standalone": alone.tolist(),
            "pooled_finetuned": out["standalone"][-1]["test/after"],
            "maml_rmse_deg": out["maml"][-1]["test/after_rmse_deg"],
            "standalone_rmse_deg": out["standalone"][-1]["test/before_rmse_deg"],
            "t": None if t is None else float(t.statistic), "p": None if t is None else float(t.pvalue),
            "maml_failures": int((maml_final > FAILURE_LOSS).sum()),
            "standalone_failures": int((alone > FAILURE_LOSS).sum()),
            "baselines": _baselines(ts, kinematic_channels(ts), pools, norm, key, mc),
            "adaptation": _adaptation(out),
            "stability": {n: stability(training_curve(h)) for n, h in out.items()},
            } | _kinematics_headline(out, maml_final, seeds)


def _adaptation(out: dict) -> dict:
    """Each adapted learner's final query loss after adaptation against before, paired over every (seed, test task)
    — each seed has its own split (`exolab.personalize.paired`). The standalone model's "after" is pooled +
    fine-tune."""
    def pick(rec, which):
        return {"per_task": np.reshape(rec[f"test/{which}_per_task"], (1, -1))}

    return {name: paired(pick(h[-1], "after"), pick(h[-1], "before"), "after", "before") for name, h in out.items()}


def _kinematics_headline(out: dict, maml_final, seeds: int) -> dict:
    """MAML against its kinematics-only twin, paired over seeds (t-test), when the twin ran."""
    if "maml_kinematics" not in out:
        return {}
    kin = np.asarray(out["maml_kinematics"][-1]["test/after"])
    t = scipy.stats.ttest_rel(maml_final, kin) if seeds > 1 else None
    return {"maml_kinematics": kin.tolist(), "maml_kinematics_rmse_deg": out["maml_kinematics"][-1][
        "test/after_rmse_deg"], "kin_t": None if t is None else float(t.statistic),
        "kin_p": None if t is None else float(t.pvalue)}


def _differences(saved: dict, now: dict, prefix: str = "") -> str:
    """'maml.epochs: 2 there, 3 here, ...' for the settings in which two run descriptions differ."""
    out = []
    for k in sorted(set(saved) | set(now)):
        a, b = saved.get(k), now.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out.append(_differences(a, b, f"{prefix}{k}."))
        elif a != b:
            out.append(f"{prefix}{k}: {a} there, {b} here")
    return ", ".join(x for x in out if x)


def _ms(v) -> str:
    """Mean ± SD (numpy's std) to 4 and 2 significant figures: the MSEs span 1e-5 to 1."""
    a = np.asarray(v, float)
    return f"{a.mean():.4g} ± {a.std():.2g}"


def baseline_table(results: dict) -> str:
    """Joint-angle RMSE (deg) of every predictor per scenario, the same query windows, and which is lowest; MAML
    against its kinematics-only twin paired over seeds."""
    names = ["MAML", "MAML, kinematics only", "standalone", *BASELINE_NAMES.values()]
    rows = ["| scenario | " + " | ".join(f"{n} (deg)" for n in names) + " | lowest | MAML vs kinematics only: t (p) |",
            "|" + "---|" * (len(names) + 3)]
    any_rows = False
    for sc, r in results.items():
        if not r.get("baselines"):
            continue
        any_rows = True
        e = {"MAML": r["maml_rmse_deg"], "standalone": r["standalone_rmse_deg"],
             **({"MAML, kinematics only": r["maml_kinematics_rmse_deg"]} if "maml_kinematics" in r else {}),
             **{n: b["rmse_deg"] for n, b in r["baselines"].items()}}
        best = min(e, key=lambda n: np.mean(e[n]))
        tp = "–" if r.get("kin_t") is None else f"{r['kin_t']:.2f} ({r['kin_p']:.3g})"
        rows.append(f"| {sc} | " + " | ".join(_ms(e[n]) if n in e else "–" for n in names) + f" | {best} | {tp} |")
    if not any_rows:
        return ""
    return ("\nJoint-angle RMSE (deg, mean ± SD over seeds) of the learners and the encoder extrapolations on the "
            "same query windows:\n\n" + "\n".join(rows) + "\n")


def adaptation_table(results: dict) -> str:
    """Query MSE before → after adaptation per scenario and learner, paired over test tasks."""
    rows = ["| scenario | learner | before | after | change | (seed, task) pairs improved | Wilcoxon p | paired t p |",
            "|---|---|---|---|---|---|---|---|"]
    for sc, r in results.items():
        for name, e in r.get("adaptation", {}).items():
            rows.append(f"| {sc} | {name} | {e['mean_b']:.4g} | {e['mean_a']:.4g} | "
                        f"{100 * (e['mean_a'] / e['mean_b'] - 1):+.2f} % | {e['tasks_a_better']} of "
                        f"{e['n_tasks']} | {e['p_value']:.3g} | {e['t_p_value']:.3g} |")
    if len(rows) == 2:
        return ""
    stab = [f"{sc}: " + ", ".join(f"{n} {'yes' if v['stable'] else 'NO'} (≤ {max(v['ratio']):.2f})"
                                  for n, v in r["stability"].items()) for sc, r in results.items() if "stability" in r]
    note = ("\nTraining stable (every seed's final training query loss at most twice its minimum; final/min): "
            + "; ".join(stab) + ".\n") if stab else ""
    return note + ("\nWhat adaptation does: final test query MSE (z-scored²) before and after adaptation, paired over "
                   "every (seed, test task):\n\n" + "\n".join(rows) + "\n")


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
    text += baseline_table(results)
    text += adaptation_table(results)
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


JOB_MAML_FIELDS = ("epochs", "eval_every", "windows_per_shot")  # MAMLConfig fields the job sets by its own flags


def _maml_options() -> type:
    """A frozen dataclass of every `MAMLConfig` field but `JOB_MAML_FIELDS`, with MAMLConfig's defaults, types and
    help (tyro reads a field's help from the class's docstring and source, so the class is named as MAMLConfig):
    the job's MAML flags are `exolab personalize`'s (`--inner-optimizer`, `--outer-lr`, `--outer-clip`, ...),
    defined once, in `learners.maml.MAMLConfig`."""
    fields = [(f.name, f.type, dataclasses.field(default=f.default)) for f in dataclasses.fields(MAMLConfig)
              if f.name not in JOB_MAML_FIELDS]
    cls = dataclasses.make_dataclass("MAMLConfig", fields, frozen=True)
    cls.__module__, cls.__qualname__, cls.__doc__ = MAMLConfig.__module__, MAMLConfig.__qualname__, MAMLConfig.__doc__
    return cls


MAMLOptions = _maml_options()


@dataclasses.dataclass(frozen=True)
class ScenariosJob:
    """The four adaptation scenarios: MAML against the standalone model over seeds (the study's Fig. 5)."""

    scenarios: tuple[str, ...] = myo.SCENARIOS  # the scenarios to run (tasks.myo.SCENARIOS)
    decoder: str = "attention"  # attention, bilstm, cnn_bilstm or ibpa (or personalize's full names)
    seeds: int = 5  # seeds, each with its own split and initialisation
    epochs: int = 4000  # outer epochs
    eval_every: int | None = None  # epochs between evaluations (None: epochs/10)
    windows: int = 16  # windows drawn per repetition
    outer_decay: Literal["constant", "cosine"] = "constant"
    """MAML's outer learning rate over the epochs: constant (the study's) or cosine decay to a tenth"""
    movement_split: Literal["load", "random"] = "load"
    """new_movements: train on the unloaded and test on the loaded movements (load), or a random 11:3 split of the 14
    movements per seed (random)"""
    small: bool = False  # the quick simulated dataset
    passive_curve: Literal["thelen", "mujoco"] = "thelen"
    """the full dataset's musculoskeletal EMG: the passive force-length curve static optimisation counts on
    (tasks.myo.MyoConfig.passive_curve)"""
    kinematics_only: bool = True  # simulated data: also train MAML on the encoder channels alone (a third learner)
    maml: MAMLOptions = MAMLOptions()  # MAML's inner loop and outer optimiser (the study's by default)

    def __post_init__(self):
        from learners.networks.decoders import DECODERS

        bad = [s for s in self.scenarios if s not in myo.SCENARIOS]
        if DECODER_ALIASES.get(self.decoder, self.decoder) not in DECODERS or bad or self.seeds < 1:
            raise ValueError(f"need a decoder of {', '.join(DECODERS)}, scenarios of {', '.join(myo.SCENARIOS)} "
                             f"and --seeds >= 1 (got {self.decoder!r}, {bad or self.scenarios}, {self.seeds})")
        self.maml_config()  # MAMLConfig's own checks, before any work

    def maml_config(self) -> MAMLConfig:
        """The MAMLConfig of the job's flags: its MAML options, --epochs, --eval-every and --windows."""
        return MAMLConfig(**dataclasses.asdict(self.maml), epochs=self.epochs,
                          eval_every=self.eval_every or max(1, self.epochs // 10), windows_per_shot=self.windows)


def run(job: ScenariosJob, out: pathlib.Path, progress: Progress | None = None, *, log=print) -> dict:
    """`compare` with the job's settings."""
    return compare(out, DECODER_ALIASES.get(job.decoder, job.decoder), job.maml_config(), job.seeds, job.small,
                   job.scenarios, log=log, progress=progress, outer_decay=job.outer_decay,
                   movement_split=job.movement_split, kinematics_only=job.kinematics_only,
                   passive_curve=job.passive_curve)


def compare(out: pathlib.Path, decoder: str, mc: MAMLConfig, seeds: int, small: bool, scenarios=myo.SCENARIOS,
            key=None, log=print, progress: Progress | None = None, dataset=None, outer_decay: str = "constant",
            movement_split: str = "load", kinematics_only: bool = True, passive_curve: str = "thelen") -> dict:
    """All `scenarios` into `out`, resuming a stopped run of the same settings (see the module docstring).
    `dataset` replaces the simulated one (then `small` only names it in the run's description); `outer_decay`
    is MAML's outer learning-rate schedule (`learners.maml.outer_adam`); `kinematics_only`: also the
    encoders-only MAML on the simulated data; `passive_curve`: the full dataset's (`tasks.myo.MyoConfig`)."""
    outer_adam(mc, outer_decay)  # a bad name fails before any work
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(0) if key is None else key
    description = {"decoder": decoder, "maml": dataclasses.asdict(mc), "seeds": seeds,
                   "data": "small" if small else "full", "key": np.asarray(jax.random.key_data(key)).tolist()}
    if outer_decay != "constant":  # named only when set, so runs saved before the option still resume
        description["outer_decay"] = outer_decay
    if movement_split != "load":
        description["movement_split"] = movement_split
    if not kinematics_only:
        description["kinematics_only"] = False
    if passive_curve != "thelen" and not small and dataset is None:
        description["passive_curve"] = passive_curve
    as_saved = json.loads(json.dumps(description))  # what a finished scenario's JSON holds: lists for tuples
    done_dir = out / "scenarios"
    results, todo = {}, []
    for sc in scenarios:
        f = done_dir / f"{sc}.json"
        if not f.exists():
            todo.append(sc)
            continue
        saved = json.loads(f.read_text())
        if saved["description"] != as_saved:
            diff = _differences(saved["description"], as_saved)
            raise ValueError(f"{out} holds results of a different run ({diff}); rerun with the same settings to "
                             f"resume, or use another --out")
        results[sc] = saved["results"]
    if len(todo) < len(scenarios):
        log(f"{len(scenarios) - len(todo)} of {len(scenarios)} scenarios already done in {done_dir}")
    if todo:
        full = dataclasses.replace(myo.default_config(), passive_curve=passive_curve)
        ds = dataset or myo_cache.dataset(myo.small_config() if small else full, key, log=log)
    for sc in todo:
        n_learners = 3 if kinematics_only and kinematic_channels(ds.tasks) else 2
        bar, on_epoch = meta_progress(progress, sc, n_learners * mc.epochs)
        try:
            results[sc] = run_scenario(ds, sc, decoder, mc, seeds, key, on_epoch, out / "checkpoints", description,
                                       outer_decay, movement_split, kinematics_only)
        finally:
            if bar:
                bar.close()
        done_dir.mkdir(exist_ok=True)
        atomic_write(done_dir / f"{sc}.json",
                     (json.dumps({"description": description, "results": results[sc]}) + "\n").encode())
        log(f"{sc}: MAML {_ms(results[sc]['maml'])}, standalone {_ms(results[sc]['standalone'])}"
            + (f", MAML kinematics only {_ms(results[sc]['maml_kinematics'])}" if "maml_kinematics" in results[sc]
               else ""))
    results = {sc: results[sc] for sc in scenarios}
    write_outputs(out, results, seeds)
    log((out / "table.md").read_text())
    return results

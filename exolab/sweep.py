"""`exolab sweep`: the study's Table I grid (decoders × N-way × K-shot, seeds) as a resumable batch job.

Each configuration meta-trains one decoder by MAML with all seeds as one vmapped program and stores
`configs/<name>.json` (written atomically) with the final test loss per seed and the learning curve;
a rerun skips configurations already stored. A configuration that fails (out of memory, invalid
N/K for the split) is stored as N/A with the reason. At the end: results.csv, table.md (mean ± SD over
seeds of the final evaluation query MSE after adaptation), statistics.md (with ≥ 2 seeds: the study's one-way
ANOVA per factor with Tukey HSD, paired t before/after adaptation with Bonferroni and Cohen's d;
`exolab.sweep_stats`), heatmap.png and curves/<name>.png.

`group` trains several configurations of one decoder as one `learners.maml_grid.GridMAML` program (the
same episodes and losses as their own runs): "ways" groups the N values of each (decoder, K), "all"
every configuration of a decoder; "none" runs one program per configuration. A group that fails to run
(memory) falls back to its configurations one by one.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import pathlib
import time
from typing import Literal

import jax
import numpy as np

from exolab import personalize
from exolab.progress import Progress
from learners.export import atomic_write
from learners.kinematic_baselines import score_all
from learners.maml import MAMLConfig, decoder_predict, make_maml
from learners.maml_grid import GridMAML
from learners.meta_train import make_evaluator, make_grid_evaluator, train
from learners.networks.decoders import RECURRENT, make_decoder
from tasks.taskset import check_episode, stats

SHORT = {"attention_cnn_lstm": "attention", "parallel_cnn_lstm": "ibpa"}


def config_name(decoder: str, ways: int, shots: int) -> str:
    return f"{SHORT.get(decoder, decoder)}_{ways}way_{shots}shot"


def _train(ts, split, st, meta, decoder: str, maml_cfg: MAMLConfig, seeds: int, key, mesh, shapes=None,
           decimate: int | None = None):
    """Meta-train maml_cfg, or the (n_way, k_shot) `shapes` as one GridMAML program: (history, wall s).
    `decimate`: the recurrent decoders' window decimation (None: make_decoder's default)."""
    norm, pools = personalize.seeded(st, seeds), personalize.seeded(split, seeds)
    hp = {"decimate": decimate} if decimate is not None and decoder in RECURRENT else {}
    dec = make_decoder(decoder, ts.horizon // ts.target_stride, ts.targets.shape[-1], **hp)
    keys = jax.random.split(jax.random.fold_in(key, 1), seeds)
    example = np.zeros((ts.window, ts.signals.shape[-1]), np.float32)
    params0 = dec.init_seeds(keys, example)
    learner = make_maml(maml_cfg, decoder_predict(dec))
    ev_key = jax.random.fold_in(key, 2)
    if shapes is None:
        ev = make_evaluator(learner, ts, pools, norm, ev_key, meta["targets_in_rad"])
    else:
        learner = GridMAML(learner, tuple(shapes))
        ev = make_grid_evaluator(learner, ts, pools, norm, ev_key, meta["targets_in_rad"])
    t = time.perf_counter()
    _, hist = train(learner, params0, ts, pools, norm, keys, epochs=maml_cfg.epochs,
                    eval_every=maml_cfg.eval_every, evaluate=ev, mesh=mesh)
    return hist, time.perf_counter() - t


def _record(hist, wall: float) -> dict:
    last = hist[-1]
    return {"status": "ok", "final_mse": last["test/after"], "final_rmse_deg": last.get("test/after_rmse_deg"),
            "before_mse": last["test/before"], "wall_s": wall, "history": hist}


def run_config(ts, split, st, meta, decoder: str, maml_cfg: MAMLConfig, seeds: int, key, mesh=None,
               decimate: int | None = None) -> dict:
    """Meta-train one configuration; returns its record (status ok, per-seed final losses, curve)."""
    return _record(*_train(ts, split, st, meta, decoder, maml_cfg, seeds, key, mesh, decimate=decimate))


def run_group(ts, split, st, meta, decoder: str, maml_cfg: MAMLConfig, shapes, seeds: int, key,
              mesh=None, decimate: int | None = None) -> list[dict]:
    """Meta-train the (n_way, k_shot) `shapes` of one decoder as one GridMAML program; one record per shape,
    each as `run_config` would give it (wall_s is the group's, shared)."""
    hist, wall = _train(ts, split, st, meta, decoder, maml_cfg, seeds, key, mesh, shapes, decimate)
    names = [config_name(decoder, n, k) for n, k in shapes]
    return [_record([{k: v if k == "epoch" else [row[c] for row in v] for k, v in r.items()} for r in hist], wall)
            | {"trained_with": names} for c in range(len(shapes))]


GROUPS = ("none", "ways", "all")


def _groups(todo, group: str) -> list[list[tuple[str, int, int]]]:
    """The configurations to train together: one each, per (decoder, K), or per decoder."""
    if group not in GROUPS:
        raise ValueError(f"group must be one of {', '.join(GROUPS)}, got {group!r}")
    if group == "none":
        return [[g] for g in todo]
    by = {}
    for d, n, k in todo:
        by.setdefault((d, k) if group == "ways" else d, []).append((d, n, k))
    return list(by.values())


def _na(e: Exception) -> dict:
    return {"status": "N/A", "reason": f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"}


@dataclasses.dataclass(frozen=True)
class SweepJob:
    """The study's Table I grid: every (decoder, N-way, K-shot) meta-trained by MAML with `seeds` restarts."""

    models: tuple[str, ...] = ("attention", "bilstm", "cnn_bilstm", "ibpa")  # decoders (personalize's names)
    ways: tuple[int, ...] = (5, 8, 10)  # N-way values (tasks per outer epoch)
    shots: tuple[int, ...] = (1, 2, 3, 4)  # K-shot values (support repetitions per task)
    seeds: int = 5  # random restarts per configuration
    epochs: int = 4000  # outer epochs per configuration
    eval_every: int | None = None  # epochs between evaluations (None: epochs/4, at most 100)
    windows: int = 16  # windows drawn per repetition
    scenario: str = "new_users"  # adaptation scenario (tasks.myo.SCENARIOS)
    small: bool = False  # the quick simulated dataset (tests, smoke runs)
    devices: int = 1  # split each configuration's seeds over this many devices
    group: Literal["none", "ways", "all"] = "none"
    """train configurations together as one padded program (same episodes and losses): ways = the N values of each
    decoder and K, all = every configuration of a decoder"""
    decimate: int | None = None
    """the recurrent decoders read the window as means of blocks of this many samples (None:
    learners.networks.decoders.DEFAULT_DECIMATE)"""

    def __post_init__(self):
        from learners.networks.decoders import DECODERS
        from tasks.myo import SCENARIOS

        bad = [m for m in self.models if personalize.DECODER_ALIASES.get(m, m) not in DECODERS]
        if bad:
            raise ValueError(f"unknown model(s) {bad}; choose from attention, bilstm, cnn_bilstm, ibpa")
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown --scenario {self.scenario!r}; choose from {', '.join(SCENARIOS)}")
        if self.seeds < 1 or min(self.ways + self.shots, default=0) < 1:
            raise ValueError("--seeds, --ways and --shots must be positive")


def run(job: SweepJob, out: pathlib.Path, progress: Progress | None = None, *, log=print) -> list[dict]:
    """`sweep` of the job's grid into `out`."""
    mc = MAMLConfig(epochs=job.epochs, eval_every=job.eval_every or max(1, min(100, job.epochs // 4)),
                    windows_per_shot=job.windows)
    data_cfg = dataclasses.replace(personalize.default_config(), small_data=job.small)
    return sweep(out, [personalize.DECODER_ALIASES.get(m, m) for m in job.models], job.ways, job.shots, job.seeds,
                 mc, data_cfg, scenario=job.scenario, progress=progress, log=log, devices=job.devices,
                 group=job.group, decimate=job.decimate)


def sweep(out: pathlib.Path, decoders, ways, shots, seeds: int, maml_cfg: MAMLConfig, data_cfg, key=None,
          scenario: str = "new_users", progress: Progress | None = None, log=print, devices: int = 1,
          group: str = "none", decimate: int | None = None) -> list[dict]:
    """Run every (decoder, N, K) not already in out/configs; write the CSV, Markdown table and plots.
    `devices` > 1 splits each configuration's seeds over that many devices; `group`: see the module;
    `decimate`: the recurrent decoders' window decimation (None: `make_decoder`'s default), stored in each
    record (a configuration already stored is not rerun, whatever its decimation: use another `out`)."""
    key = jax.random.PRNGKey(0) if key is None else key
    mesh = personalize.seed_mesh(devices, seeds)
    (out / "configs").mkdir(parents=True, exist_ok=True)
    grid = list(itertools.product(decoders, ways, shots))
    todo = [g for g in grid if not (out / "configs" / f"{config_name(*g)}.json").exists()]
    groups = _groups(todo, group)
    log(f"{len(grid)} configurations, {len(grid) - len(todo)} already done in {out / 'configs'}")
    if todo:
        ts, split, meta = personalize.build_data(data_cfg, key, scenario=scenario, log=log)
        st = stats(ts, split["train_tasks"], split["train_shots"])
        bar = progress("sweep", len(todo), "config") if progress else None
        done = []

        def store(dec, n, k, rec):
            rec |= {"decoder": dec, "ways": n, "shots": k, "seeds": seeds, "epochs": maml_cfg.epochs}
            if decimate is not None and dec in RECURRENT:
                rec["decimate"] = decimate
            atomic_write(out / "configs" / f"{config_name(dec, n, k)}.json", (json.dumps(rec) + "\n").encode())
            done.append(config_name(dec, n, k))
            if bar:
                bar.update(len(done))

        def run_alone(dec, n, k):
            try:
                return run_config(ts, split, st, meta, dec, dataclasses.replace(maml_cfg, n_way=n, k_shot=k),
                                  seeds, key, mesh, decimate)
            except (ValueError, MemoryError, jax.errors.JaxRuntimeError) as e:
                return _na(e)

        for members in groups:
            if bar:
                bar.update(len(done), " + ".join(config_name(*g) for g in members))
            if len(members) == 1:
                store(*members[0], run_alone(*members[0]))
                continue
            runnable = []
            for d, n, k in members:  # a configuration the split cannot hold is N/A before the group runs
                try:
                    check_episode(n, k, len(split["train_tasks"]), len(split["train_shots"]))
                    runnable.append((d, n, k))
                except ValueError as e:
                    store(d, n, k, _na(e))
            try:
                recs = run_group(ts, split, st, meta, members[0][0], maml_cfg, [(n, k) for _, n, k in runnable],
                                 seeds, key, mesh, decimate) if runnable else []
            except (MemoryError, jax.errors.JaxRuntimeError) as e:
                log(f"group {[config_name(*g) for g in runnable]} failed ({type(e).__name__}); one by one instead")
                recs = [run_alone(*g) for g in runnable]
            for g, rec in zip(runnable, recs, strict=True):
                store(*g, rec)
        if bar:
            bar.close()
    records = [json.loads((out / "configs" / f"{config_name(*g)}.json").read_text()) for g in grid]
    base = out / "baselines.json"
    if not base.exists():
        if not todo:
            ts, split, meta = personalize.build_data(data_cfg, key, scenario=scenario, log=log)
            st = stats(ts, split["train_tasks"], split["train_shots"])
        atomic_write(base, (json.dumps(baselines(ts, split, st, meta, shots, seeds, maml_cfg, key)) + "\n").encode())
    write_outputs(out, records, decoders, ways, shots, json.loads(base.read_text()))
    return records


def baselines(ts, split, st, meta, shots, seeds: int, maml_cfg: MAMLConfig, key) -> dict:
    """{K: {baseline name: per-seed final MSE}}: the encoder extrapolations (`learners.kinematic_baselines`) and the
    ridge regressions (`personalize.ridge_rows`: pooled and calibrated on the K support shots, on all channels,
    without the EMG where the data have it, and on the encoder channels alone) on the query windows the K-shot
    evaluation draws (the learners' evaluation key); {} without encoder channels."""
    kin = meta.get("kinematic_channels")
    if not kin:
        return {}
    norm, pools = personalize.seeded(st, seeds), personalize.seeded(split, seeds)
    try:  # the ridge regression corrects the encoder extrapolation, as the decoders do
        _, prior = personalize.decoder_prior("auto", ts, split, st, kin, jax.random.fold_in(key, 4))
    except ValueError:  # encoder channels not normalised like the targets: it predicts the targets themselves
        prior = ()
    out = {}
    for k in shots:
        try:
            r = score_all(ts, pools, norm, key, kin, split["train_tasks"], split["train_shots"], st, k_shot=k,
                          windows_per_shot=maml_cfg.eval_windows_per_shot)
        except ValueError:  # K leaves no query shot: N/A like the learners
            continue
        out[str(k)] = {name: np.asarray(r[kind]["test/after"]).tolist()
                       for kind, name in personalize.BASELINE_NAMES.items()}
        ridge = personalize.ridge_rows(ts, split, pools, norm, st, key, kin, prior,
                                       dataclasses.replace(maml_cfg, k_shot=k), meta["targets_in_rad"])
        out[str(k)] |= {name: np.asarray(v["mse"]).tolist() for name, v in ridge.items()}
    return out


def _cell(r: dict) -> str:
    if r["status"] != "ok":
        return "N/A"
    a = np.asarray(r["final_mse"])
    return f"{a.mean():.3f} ± {a.std():.3f}"


def write_outputs(out: pathlib.Path, records: list[dict], decoders, ways, shots, base: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["decoder,ways,shots,seeds,epochs,status,final_mse_mean,final_mse_sd,final_rmse_deg_mean,wall_s,"
             "trained_with,reason"]  # trained_with: the configurations of a grouped run, which share its wall_s
    for r in records:
        ok = r["status"] == "ok"
        m = np.asarray(r["final_mse"]) if ok else np.array([np.nan])
        deg = np.mean(r["final_rmse_deg"]) if ok and r.get("final_rmse_deg") is not None else np.nan
        reason = r.get("reason", "").replace(",", ";").replace("\n", " ")
        lines.append(f"{r['decoder']},{r['ways']},{r['shots']},{r['seeds']},{r['epochs']},{r['status']},"
                     f"{m.mean():.5f},{m.std():.5f},{deg:.3f},{r.get('wall_s', float('nan')):.1f},"
                     f"{';'.join(r.get('trained_with', []))},{reason}")
    atomic_write(out / "results.csv", ("\n".join(lines) + "\n").encode())
    by = {(r["decoder"], r["ways"], r["shots"]): r for r in records}
    head = "| decoder | N-way | " + " | ".join(f"{k}-shot" for k in shots) + " |"
    md = ["Final evaluation query MSE after adaptation (z-scored targets², mean ± SD over seeds)", "", head,
          "|---|---|" + "---|" * len(shots)]
    for d in decoders:
        for n in ways:
            md.append(f"| {SHORT.get(d, d)} | {n} | " + " | ".join(_cell(by[(d, n, k)]) for k in shots) + " |")
    for name in dict.fromkeys(n for row in (base or {}).values() for n in row):
        cells = [f"{np.mean(base[str(k)][name]):.3f} ± {np.std(base[str(k)][name]):.3f}" if str(k) in base else "N/A"
                 for k in shots]
        md.append(f"| baseline: {name} | – | " + " | ".join(cells) + " |")
    atomic_write(out / "table.md", ("\n".join(md) + "\n").encode())
    ok = [r for r in records if r["status"] == "ok"]
    if ok and min(np.size(r["final_mse"]) for r in ok) >= 2:  # the study's statistics need ≥ 2 seeds
        from exolab.sweep_stats import format_statistics

        atomic_write(out / "statistics.md", format_statistics(records).encode())

    fig, axes = plt.subplots(1, len(decoders), figsize=(3.2 * len(decoders) + 1, 3.2), squeeze=False)
    grid = np.array([[[np.mean(by[(d, n, k)]["final_mse"]) if by[(d, n, k)]["status"] == "ok" else np.nan
                       for k in shots] for n in ways] for d in decoders])
    vmin, vmax = np.nanmin(grid) if np.isfinite(grid).any() else 0, np.nanmax(grid) if np.isfinite(grid).any() else 1
    for ax, d, g in zip(axes[0], decoders, grid, strict=True):
        ax.set_facecolor("0.85")  # N/A cells
        im = ax.imshow(g, cmap="viridis_r", vmin=vmin, vmax=vmax)
        for (i, j), v in np.ndenumerate(g):
            ax.text(j, i, "N/A" if np.isnan(v) else f"{v:.3f}", ha="center", va="center", fontsize=8,
                    color="k" if np.isnan(v) else "w")
        ax.set_xticks(range(len(shots)), [f"{k}-shot" for k in shots])
        ax.set_yticks(range(len(ways)), [f"{n}-way" for n in ways])
        ax.set_title(SHORT.get(d, d))
    fig.colorbar(im, ax=axes[0].tolist(), label="query MSE after adaptation")
    fig.savefig(out / "heatmap.png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    (out / "curves").mkdir(exist_ok=True)
    for r in records:
        if r["status"] != "ok":
            continue
        fig, ax = plt.subplots(figsize=(5, 3.2))
        ep = [h["epoch"] for h in r["history"]]
        for key, label in (("train/query_loss", "train query"), ("test/before", "test before adaptation"),
                           ("test/after", "test after adaptation")):
            v = np.asarray([h[key] for h in r["history"]])
            ax.plot(ep, v.mean(1), label=label)
            ax.fill_between(ep, v.min(1), v.max(1), alpha=0.2)
        ax.set_xlabel("outer epoch")
        ax.set_ylabel("query MSE (z-scored²)")
        ax.set_yscale("log")
        ax.set_title(config_name(r["decoder"], r["ways"], r["shots"]))
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "curves" / f"{config_name(r['decoder'], r['ways'], r['shots'])}.png", dpi=100)
        plt.close(fig)

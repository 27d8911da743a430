"""`exolab personalize`: meta-train a decoder on some users, personalise it to unseen ones in a few shots.

Synthetic default (the study's online phase): meta-train on 6 simulated users' unloaded movements, then
adapt to the 2 unseen users' loaded movements from one repetition each with the inner loop's 2 gradient
steps. `--data ninapro`: the same protocol on NinaPro DB1 (`--data-dir`, default ../shared/data; meta-train
on movements 1–9 of all but the test subjects — by default the highest-numbered third — and personalise to
movements 10–12 of the test subjects). Three learners share one network, one data split and one test episode:

- maml: meta-trained, then adapted with the inner loop;
- pooled: trained conventionally on the pooled training windows (the study's standalone model), tested as is
  ("standalone") and after the same inner-loop fine-tuning ("pooled+fine-tune");
- scratch: a fresh network trained only on the new task's support shots (Adam, `scratch_steps`);
- maml, kinematics only: the same network, training and adaptation with every input channel but the three
  encoder angles zeroed — what the EMG and IMU channels add is the gap between it and maml;
- hold / constant velocity / constant acceleration: extrapolations of the window's own encoder channels
  (`learners.kinematic_baselines`, fit length tuned on the training tasks).

Every predictor is scored on the same query windows of the test tasks, in z-scored units and in degrees;
the headline is maml against its kinematics-only twin, paired over test tasks (Wilcoxon signed-rank).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from exolab.progress import Progress, meta_progress
from learners import export
from learners.checkpoint import Checkpointer
from learners.kinematic_baselines import best_fit, score_all, target_offsets
from learners.maml import MAMLConfig, decoder_predict, make_maml
from learners.meta_train import make_evaluator, stability, train, training_curve
from learners.networks.decoders import make_decoder, pooled_conv
from learners.pooled import make_pooled
from tasks import myo, myo_cache
from tasks.taskset import stats

DECODER_ALIASES = {"attention": "attention_cnn_lstm", "ibpa": "parallel_cnn_lstm"}


@dataclasses.dataclass(frozen=True)
class PersonalizeConfig:
    """`exolab personalize`: meta-train a decoder by MAML, personalise it to unseen users, compare baselines."""

    data: Literal["synthetic", "ninapro"] = "synthetic"  # simulated exo3 users, or real NinaPro DB1 recordings
    data_dir: str | None = None  # ninapro: the folder of S<n>_A1_E1.mat files (None: ../shared/data's)
    test_subjects: tuple[int, ...] | None = None
    """ninapro: subjects to personalise to, never meta-trained on (None: the highest-numbered third of the folder's)"""
    calibration: bool = True  # ninapro: targets relative to each subject's rest posture (tasks.ninapro), all learners
    full: bool = False  # the study's scale: 4000 epochs, 5 seeds, 16 windows per shot, ≈21 s repetitions
    small_data: bool = False  # the quick simulated dataset (tests, notebook)
    decoder: str = "attention_cnn_lstm"
    """attention_cnn_lstm (alias attention), bilstm, cnn_bilstm or parallel_cnn_lstm (alias ibpa)"""
    seeds: int = 1  # random restarts run as one vmapped program
    maml: MAMLConfig = MAMLConfig(epochs=100, eval_every=25, windows_per_shot=8, eval_windows_per_shot=32)
    pooled_lr: float = 1e-3  # Adam learning rate of the pooled (standalone) model
    scratch_steps: int = 10  # Adam steps of the from-scratch baseline on the new task's support shots
    scratch_lr: float = 1e-3  # its learning rate
    emg: Literal["torque", "musculo"] | None = None
    """synthetic data: where the simulated EMG comes from — musculo (None: the dataset's default): the excitations
    that make each user's MyoSuite/MoBL arm perform the movement; torque: the joint torques split over 9 muscles
    by fixed moment arms (quicker to simulate)"""
    passive_curve: Literal["thelen", "mujoco"] = "thelen"
    """synthetic data with musculo EMG: the muscles' passive force-length curve static optimisation counts on —
    Thelen 2003's (OpenSim's muscle, which MoBL was built with) or MuJoCo's with myo-sim's parameters (up to 4×
    larger at the hanging arm, so flexions start with the extensors letting go; docs/s1_musculoskeletal.md)"""
    horizon_ms: float | None = None
    """time from the window's end to the last predicted sample (synthetic data; None: the dataset's, see
    docs/s1_personalisation.md)"""
    kinematics_only: bool = True  # also train the kinematics-only decoder (the headline comparison)
    prior: Literal["auto", "none", "hold", "velocity", "acceleration"] = "auto"
    """synthetic data: the decoders predict the correction to this extrapolation of the encoder channels (fit tuned on
    the training tasks; auto: the better of velocity and acceleration there; none: the angles themselves, as the
    study's decoder)"""
    devices: int = 1  # split the seeds over this many devices (seeds must be a multiple)

    def __post_init__(self):
        from learners.networks.decoders import DECODERS

        if DECODER_ALIASES.get(self.decoder, self.decoder) not in DECODERS:
            raise ValueError(f"unknown --decoder {self.decoder!r}; choose from {', '.join(DECODERS)} "
                             f"(or the aliases {', '.join(DECODER_ALIASES)})")
        if self.data == "ninapro" and self.emg is not None:
            raise ValueError("--emg chooses how simulated EMG is made; it does not apply to --data ninapro")
        if self.data != "ninapro" and (self.data_dir or self.test_subjects or not self.calibration):
            raise ValueError("--data-dir, --test-subjects and --no-calibration apply to --data ninapro")
        if self.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {self.seeds}")
        if self.horizon_ms is not None and not self.horizon_ms > 0:
            raise ValueError(f"--horizon-ms must be > 0, got {self.horizon_ms}")


def default_config(full: bool = False, data: str = "synthetic") -> PersonalizeConfig:
    """Embedded default (CPU, minutes) or the study's scale (`full`: 4000 epochs, 16 windows per shot)."""
    if full:
        return PersonalizeConfig(data=data, full=True, seeds=5, maml=MAMLConfig(windows_per_shot=16))
    return PersonalizeConfig(data=data)


def build_data(cfg: PersonalizeConfig, key, progress=None, scenario: str = "new_users_new_movements", log=None):
    """(un-normalised TaskSet, split dict, metadata dict) for the configured data source; the simulated dataset
    comes from `tasks.myo_cache` when this code simulated it before (`log` hears which)."""
    if cfg.data == "synthetic":
        mcfg = myo.small_config() if cfg.small_data else myo.study_config() if cfg.full else myo.default_config()
        mcfg = dataclasses.replace(mcfg, emg_source=cfg.emg or mcfg.emg_source, passive_curve=cfg.passive_curve)
        ds = myo_cache.dataset(mcfg, key, progress=progress, log=log)
        split = myo.scenario_split(ds, scenario, seed=0)
        ts = ds.tasks
        if cfg.horizon_ms is not None:
            horizon, stride = myo.horizon_samples(cfg.horizon_ms, ts.horizon // ts.target_stride)
            ts = ts.replace(horizon=horizon, target_stride=stride)
        return ts, split, {"kinematic_channels": list(myo.ENCODER_CHANNELS),
                           "horizon_ms": ts.horizon / myo.S.EMG_HZ * 1e3,
                           "source": "simulated exo3, 8 users × 14 movements × 5 repetitions"
                           + (", EMG from MyoSuite/MoBL arms" if mcfg.emg_source == "musculo"
                              else ", EMG from joint torques"),
                                 "scenario": scenario, "targets": "3 joint angles (rad)",
                                 "targets_in_rad": True, "sample_hz": 1925.125,
                                 "stride_samples": 30}
    if cfg.data == "ninapro":
        return _ninapro_data(cfg)
    raise ValueError(f"--data must be 'synthetic' or 'ninapro', got {cfg.data!r}")


def _ninapro_data(cfg: PersonalizeConfig):
    from tasks import ninapro

    folder = pathlib.Path(cfg.data_dir) if cfg.data_dir is not None else ninapro.DEFAULT_DIR
    subjects = list(ninapro.subject_files(folder))
    test_s = ninapro.default_test_subjects(subjects) if cfg.test_subjects is None else sorted(set(cfg.test_subjects))
    unknown = sorted(set(test_s) - set(subjects))
    if unknown or len(test_s) == len(subjects):
        raise ValueError(f"test subjects {test_s} must be some, not all, of the subjects in {folder}: {subjects}"
                         + (f" ({unknown} are not there)" if unknown else ""))
    train_s = [s for s in subjects if s not in test_s]
    ts = ninapro.load_tasks(folder, subjects=subjects, calibrate=cfg.calibration)
    subj = np.array([int(n.split("/")[0][1:]) for n in ts.task_names])
    mov = np.array([int(n.split("/")[1][1:]) for n in ts.task_names])
    train_t = np.flatnonzero(np.isin(subj, train_s) & (mov <= 9))
    test_t = np.flatnonzero(np.isin(subj, test_s) & (mov > 9))
    every = np.arange(ts.n_shots)
    split = {"train_tasks": train_t, "test_tasks": test_t, "train_shots": every, "test_shots": every}
    return ts, split, {"kinematic_channels": None, "horizon_ms": ts.horizon / ninapro.FS_HZ * 1e3,
                       "source": "NinaPro DB1 exercise 1",
                       "scenario": f"subjects {ninapro.subject_label(train_s)} movements 1-9 → subjects "
                                   f"{ninapro.subject_label(test_s)} movements 10-12",
                       "train_subjects": train_s, "test_subjects": test_s, "data_dir": str(folder),
                       "targets": "22 glove sensors (raw units" + (", relative to the subject's rest posture)"
                                                                    if cfg.calibration else ")"),
                       "targets_in_rad": False, "sample_hz": 100.0,
                       "stride_samples": 1}


def seeded(x, n):
    return jax.tree.map(lambda a: jnp.broadcast_to(jnp.asarray(a), (n, *np.shape(a))), x)


def seed_mesh(devices: int, seeds: int):
    """A device mesh for splitting `seeds` restarts over `devices` devices, or None for one device."""
    if devices < 1 or seeds % devices:
        raise ValueError(f"--seeds ({seeds}) must be a positive multiple of --devices ({devices})")
    if devices == 1:
        return None
    from learners.sharding import device_mesh

    return device_mesh(devices)


def run(cfg: PersonalizeConfig, out: pathlib.Path, progress: Progress | None = None, *, key=None,
        log=print) -> dict[str, Any]:
    """The whole job; writes checkpoints, export, results.json, summary.md and plots under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(0) if key is None else key
    mesh = seed_mesh(cfg.devices, cfg.seeds)  # before any work: a bad request fails at once
    decoder_name = DECODER_ALIASES.get(cfg.decoder, cfg.decoder)
    t0 = time.perf_counter()
    ts, split, meta = build_data(cfg, key, log=log)
    log(f"data: {meta['source']}, {ts.n_tasks} tasks × {ts.n_shots} shots, window {ts.window} samples "
        f"({time.perf_counter() - t0:.0f} s); split {meta['scenario']}: {len(split['train_tasks'])} train / "
        f"{len(split['test_tasks'])} test tasks")
    st = stats(ts, split["train_tasks"], split["train_shots"])
    S = cfg.seeds
    norm, pools = seeded(st, S), seeded(split, S)
    horizon = ts.horizon // ts.target_stride
    kin = meta["kinematic_channels"]
    residual, prior = decoder_prior(cfg.prior, ts, split, st, kin, jax.random.fold_in(key, 4))
    dec = make_decoder(decoder_name, horizon, ts.targets.shape[-1], residual=residual, prior=prior)
    example = np.zeros((ts.window, ts.signals.shape[-1]), np.float32)
    keys = jax.random.split(jax.random.fold_in(key, 1), S)
    params0 = dec.init_seeds(keys, example)
    predict = decoder_predict(dec)
    mc = cfg.maml
    maml = make_maml(mc, predict)
    evaluate = make_evaluator(maml, ts, pools, norm, jax.random.fold_in(key, 2), meta["targets_in_rad"])
    description = {"decoder": dec.describe(), "maml": dataclasses.asdict(mc), "data": cfg.data, "seeds": S}

    histories, states = {}, {}
    pooled = make_pooled(mc, decoder_predict(dec.with_conv(pooled_conv(S))), lr=cfg.pooled_lr)
    learners = [("maml", maml), ("pooled", pooled)]
    evaluators = {}
    if kin is not None and cfg.kinematics_only:
        mask = jnp.zeros(ts.signals.shape[-1]).at[jnp.asarray(kin)].set(1.0)
        maml_kin = make_maml(mc, lambda p, x: predict(p, x * mask))
        learners.append(("maml_kinematics", maml_kin))
        evaluators["maml_kinematics"] = make_evaluator(maml_kin, ts, pools, norm, jax.random.fold_in(key, 2),
                                                       meta["targets_in_rad"])
    for name, learner in learners:
        ckpt = Checkpointer(out / "checkpoints" / name, every=mc.eval_every)
        bar, on_epoch = meta_progress(progress, name, mc.epochs)
        t = time.perf_counter()
        states[name], histories[name] = train(
            learner, params0, ts, pools, norm, keys, epochs=mc.epochs, eval_every=mc.eval_every,
            evaluate=evaluators.get(name, evaluate), checkpointer=ckpt, description=description | {"learner": name},
            progress=on_epoch, mesh=mesh)
        ckpt.close()
        if bar:
            bar.close()
        log(f"{name}: {mc.epochs} epochs in {time.perf_counter() - t:.0f} s (this process)")

    scratch = make_maml(dataclasses.replace(mc, inner_optimizer="adam", inner_lr=cfg.scratch_lr,
                                            inner_steps=cfg.scratch_steps, inner_lr_mode="fixed",
                                            rates_outer_lr=None, adapt_only="all", head=()), predict)
    scratch_eval = make_evaluator(scratch, ts, pools, norm, jax.random.fold_in(key, 2), meta["targets_in_rad"])
    final = {
        "maml": _pick(histories["maml"][-1], "after"),
        "pooled (standalone)": _pick(histories["pooled"][-1], "before"),
        "pooled+fine-tune": _pick(histories["pooled"][-1], "after"),
        "scratch": _pick(scratch_eval(params0), "after"),
    }
    if "maml_kinematics" in histories:
        final["maml, kinematics only"] = _pick(histories["maml_kinematics"][-1], "after")
    if kin is not None:
        final |= _baselines(ts, split, pools, norm, st, key, kin, mc)
    final |= ridge_rows(ts, split, pools, norm, st, key, kin, prior, mc, meta["targets_in_rad"])
    maml_before = _pick(histories["maml"][-1], "before")
    before = {"maml": maml_before, "pooled+fine-tune": final["pooled (standalone)"]}
    if "maml_kinematics" in histories:
        before["maml, kinematics only"] = _pick(histories["maml_kinematics"][-1], "before")
    meta_params = jax.tree.map(lambda a: a[0], states["maml"].params)
    adapted, timing = _adapt_and_time(maml, dec, meta_params, ts, split, st, key)
    results = {"meta": meta, "config": description, "final": final, "maml_before_adaptation": maml_before,
               "adaptation": adaptation_effects(final, before), "timing": timing, "histories": histories,
               "stability": {n: stability(training_curve(h)) for n, h in histories.items()}}
    if "maml, kinematics only" in final:
        results["headline"] = paired(final["maml"], final["maml, kinematics only"], "maml", "maml, kinematics only")
    if RIDGE_NAMES["pooled"] + RIDGE_NO_EMG_SUFFIX in final:  # what the EMG adds to the field's regressor
        results["ridge_emg"] = {proto: paired(final[name], final[name + RIDGE_NO_EMG_SUFFIX], name,
                                              name + RIDGE_NO_EMG_SUFFIX) for proto, name in RIDGE_NAMES.items()}
    _write_json(out / "results.json", results)

    export.save(out / "decoder", lambda w: dec.apply(adapted, (w - st[0][0]) / st[0][1]) * st[1][1] + st[1][0],
                example, {"network": dec.describe(), "input_normalisation": {"mean": st[0][0], "std": st[0][1]},
                          "output": "future joint angles (T, D), de-normalised", "sample_hz": meta["sample_hz"],
                          "window_samples": ts.window, "stride_samples": meta["stride_samples"],
                          "note": "meta-parameters adapted to the first test task"})
    from exolab import personalize_plots

    plots = [personalize_plots.curves(histories, out / "curves.png", meta, final),
             personalize_plots.prediction(dec, adapted, maml.network(meta_params), ts, split, st, meta,
                                          out / "prediction.png")]
    summary = format_summary(results)
    export.atomic_write(out / "summary.md", (summary + "\n").encode())
    log(summary)
    log(f"\nwrote {out / 'results.json'}, {out / 'summary.md'}, {', '.join(map(str, plots))}, "
        f"checkpoints in {out / 'checkpoints'}, exported decoder in {out / 'decoder'}")
    return results


def _pick(record: dict, which: str) -> dict:
    r = {"mse": record[f"test/{which}"], "per_task": record[f"test/{which}_per_task"]}
    if f"test/{which}_rmse_deg" in record:
        r["rmse_deg"] = record[f"test/{which}_rmse_deg"]
    return r


PRIORS = ("auto", "none", "hold", "velocity", "acceleration")


def decoder_prior(kind: str, ts, split, st, kin, key) -> tuple[tuple, tuple]:
    """(residual channels, prior) of `make_decoder` for a PersonalizeConfig.prior: the encoder channels, and the
    extrapolation with its fit length tuned on the training tasks (as the baselines' are)."""
    if kind not in PRIORS:
        raise ValueError(f"prior must be one of {', '.join(PRIORS)}, got {kind!r}")
    if kind == "none" or not kin:
        return (), ()
    kin = list(kin)
    if not all(np.allclose(a[kin], b, rtol=1e-4) for a, b in zip(st[0], st[1], strict=True)):
        raise ValueError("a decoder prior needs the encoder channels normalised like the targets")
    if kind == "hold":
        return tuple(kin), ()
    offsets = target_offsets(ts)
    kinds = ("velocity", "acceleration") if kind == "auto" else (kind,)
    fits = {k: best_fit(ts, split["train_tasks"], split["train_shots"], st, key, kin, offsets, k) for k in kinds}
    kind = min(fits, key=lambda k: fits[k][1])
    return tuple(kin), (kind, fits[kind][0], tuple(offsets.tolist()))


BASELINE_NAMES = {"hold": "hold last encoder reading", "velocity": "constant velocity",
                  "acceleration": "constant acceleration"}


def _baselines(ts, split, pools, norm, st, key, channels, mc) -> dict:
    """The encoder extrapolations scored on the learners' query windows; fit lengths tuned on training tasks."""
    r = score_all(ts, pools, norm, key, channels, split["train_tasks"], split["train_shots"], st, k_shot=mc.k_shot,
                  windows_per_shot=mc.eval_windows_per_shot)
    return {name: _pick(r[kind], "after") | {"fit_samples": r[kind]["fit_samples"]}
            for kind, name in BASELINE_NAMES.items()}


RIDGE_NAMES = {"pooled": "ridge on window features (pooled)", "calibration": "ridge, calibrated on the shot"}


RIDGE_KIN_SUFFIX = ", encoder channels only"
RIDGE_NO_EMG_SUFFIX = ", IMU and encoder channels (no EMG)"
EMG_CHANNELS = tuple(range(9))  # the simulated TaskSet's first 9 channels are the EMG envelopes (tasks.myo)


def reference_predictors(ts, split, st, key, mc: MAMLConfig, seeds: int = 1, prior: str = "auto") -> dict:
    """The main job's rows that need no network training, on a simulated TaskSet: the encoder extrapolations and
    the ridge regressions (`ridge_rows`: all channels, no EMG, encoders alone), scored on the learners' query
    windows."""
    kin = list(myo.ENCODER_CHANNELS)
    norm, pools = seeded(st, seeds), seeded(split, seeds)
    _, prior_fit = decoder_prior(prior, ts, split, st, kin, jax.random.fold_in(key, 4))
    return (_baselines(ts, split, pools, norm, st, key, kin, mc)
            | ridge_rows(ts, split, pools, norm, st, key, kin, prior_fit, mc, True))


def ridge_rows(ts, split, pools, norm, st, key, kin, prior, mc, targets_in_rad) -> dict:
    """The field's standard regressor (`learners.ridge_baseline`), pooled and per-user calibrated, on the learners'
    query windows; its features and penalty chosen on the training tasks. With encoder channels, also its twin
    on the encoder channels alone and on every channel but the EMG (what the EMG and the IMU add to the field's
    method)."""
    from learners.ridge_baseline import make_ridge_evaluator

    out = {}
    sets = [("", None)]
    if kin is not None:
        no_emg = [c for c in range(ts.signals.shape[-1]) if c not in EMG_CHANNELS]
        sets += [(RIDGE_NO_EMG_SUFFIX, no_emg)] if len(no_emg) > len(kin) else []  # the simulated data's layout
        sets += [(RIDGE_KIN_SUFFIX, kin)]
    for suffix, channels in sets:
        r = make_ridge_evaluator(ts, pools, norm, jax.random.fold_in(key, 2), kin, prior, split["train_tasks"],
                                 split["train_shots"], st, k_shot=mc.k_shot,
                                 windows_per_shot=mc.eval_windows_per_shot, targets_in_rad=targets_in_rad,
                                 channels=channels)()
        out |= {name + suffix: _pick(r[k], "after") | {"lambda": r[k]["lambda"]} for k, name in RIDGE_NAMES.items()}
    return out


def paired(a: dict, b: dict, name_a: str, name_b: str) -> dict:
    """a's against b's per-test-task loss (each task's mean over seeds), paired over test tasks: Wilcoxon
    signed-rank (the headline's test) and the paired t-test (the study's), two-sided; p = 1 when no task differs."""
    import scipy.stats

    x, y = (np.asarray(r["per_task"], float).mean(0) for r in (a, b))  # (S, n_test) → (n_test,)
    same = bool(np.all(x == y))
    w = (np.nan, 1.0) if same else scipy.stats.wilcoxon(x, y)
    t = (np.nan, 1.0) if same else scipy.stats.ttest_rel(x, y)
    better = "neither" if same else name_a if np.median(x - y) < 0 else name_b
    return {"a": name_a, "b": name_b, "n_tasks": len(x), "mean_a": float(x.mean()), "mean_b": float(y.mean()),
            "median_difference": float(np.median(x - y)), "tasks_a_better": int(np.sum(x < y)),
            "wilcoxon_statistic": float(w[0]), "p_value": float(w[1]), "t_statistic": float(t[0]),
            "t_p_value": float(t[1]), "better": better}


def adaptation_effects(final: dict, before: dict) -> dict:
    """For every adapted learner, its query loss after adaptation against before (`paired`, a = after)."""
    return {name: paired(final[name], b, "after", "before") for name, b in before.items() if name in final}


def _format_adaptation(effects: dict) -> list[str]:
    rows = ["| learner | loss before | loss after | change | tasks improved | Wilcoxon p | paired t p |",
            "|---|---|---|---|---|---|---|"]
    for name, e in effects.items():
        change = 100 * (e["mean_a"] / e["mean_b"] - 1)
        rows.append(f"| {name} | {e['mean_b']:.4g} | {e['mean_a']:.4g} | {change:+.2f} % "
                    f"| {e['tasks_a_better']} of {e['n_tasks']} | {e['p_value']:.3g} | {e['t_p_value']:.3g} |")
    return rows


def _one_shot(ts, split, st, key, maml):
    from tasks.taskset import normalise_episode, sample_episode

    ep = sample_episode(jax.random.fold_in(key, 3), ts, split["test_tasks"][:1], 1, maml.config.k_shot,
                        maml.config.eval_windows_per_shot, split["test_shots"])
    return normalise_episode(ep, *st)


def _adapt_and_time(maml, dec, params, ts, split, st, key) -> tuple[Any, dict]:
    """The meta-parameters adapted to one shot of the first test task, and the adaptation time (inner loop on
    that shot's support windows) and single-window inference latency, ms: one compiled adaptation for both."""
    ep = _one_shot(ts, split, st, key, maml)
    adapt = jax.jit(lambda p, x, y: maml.adapt(p, x, y)[0])
    infer = jax.jit(lambda p, w: dec.apply(p, w))
    x, y, w = ep.support_x[0], ep.support_y[0], ep.query_x[0, 0]
    out = {}
    adapted = adapt(params, x, y)
    for name, f, args in (("adaptation_ms", adapt, (params, x, y)),
                          ("inference_ms", infer, (maml.network(params), w))):
        jax.block_until_ready(f(*args))
        n, t = 0, time.perf_counter()
        while n < 3 or time.perf_counter() - t < 1.0:
            jax.block_until_ready(f(*args))
            n += 1
        out[name] = (time.perf_counter() - t) / n * 1e3
    out["support_windows"] = int(x.shape[0])
    out["device"] = jax.devices()[0].device_kind
    return adapted, out


def _write_json(path: pathlib.Path, obj) -> None:
    export.atomic_write(path, (json.dumps(export.jsonable(obj), indent=2) + "\n").encode())


def _ms(v, fmt: str = ".3f") -> str:
    a = np.asarray(v, float)
    return f"{a.mean():{fmt}} ± {a.std():{fmt}}" if a.size > 1 else f"{a.mean():{fmt}}"


def _prior_note(results: dict) -> str:
    d = results["config"]["decoder"]
    if d.get("prior"):
        kind, fit, _ = d["prior"]
        return (f" The decoders predict the correction to constant-{kind} extrapolation of the encoders (a fit through "
                f"the last {fit} samples).")
    return " The decoders predict the change from the last encoder reading." if d.get("residual") else ""


def format_summary(results: dict) -> str:
    """Markdown table of every predictor's test loss, the headline paired test, adaptation time and latency."""
    m = results["meta"]
    deg = m["targets_in_rad"]
    rows = ["| predictor | query MSE (z-scored targets²) |" + (" joint-angle RMSE (deg) |" if deg else ""),
            "|---|---|" + ("---|" if deg else "")]
    entries = [("maml, before adaptation", results["maml_before_adaptation"])] + list(results["final"].items())
    for name, r in entries:
        rows.append(f"| {name} | {_ms(r['mse'], '.3g')} |" + (f" {_ms(r['rmse_deg'])} |" if "rmse_deg" in r else ""))
    t = results["timing"]
    best = min(results["final"], key=lambda k: np.mean(results["final"][k]["mse"]))
    seeds = results["config"]["seeds"]
    lines = [f"## Personalisation — {m['source']}; {m['scenario']}", "",
             f"Targets {m['horizon_ms']:.1f} ms ahead (the last of {m.get('n_targets', 5)}); "
             f"{seeds} seed{'s' if seeds > 1 else ''} (mean ± SD over seeds); "
             f"{len(np.ravel(results['final']['maml']['per_task'][0]))} test tasks." + _prior_note(results), "",
             *rows, "",
             f"Lowest test loss: **{best}**. Loss > 2 counts as a failed adaptation (the study's line)."]
    h = results.get("headline")
    if h:
        lines.append(f"EMG + IMU + encoders against encoders only (same network, training and adaptation): "
                     f"**{h['better']}** is better; {h['a']} beats {h['b']} on {h['tasks_a_better']} of "
                     f"{h['n_tasks']} test tasks, median difference {h['median_difference']:+.3g}, Wilcoxon "
                     f"signed-rank p = {h['p_value']:.3g}.")
    for h in results.get("ridge_emg", {}).values():
        lines.append(f"What the EMG adds to the ridge regression (all channels against the same without the EMG): "
                     f"**{h['better']}** is better; {h['a']} beats {h['b']} on {h['tasks_a_better']} of "
                     f"{h['n_tasks']} test tasks, Wilcoxon p = {h['p_value']:.3g}.")
    if results.get("stability"):
        lines.append("Training stable (every seed's final training query loss at most twice its minimum): "
                     + ", ".join(f"{n} {'yes' if v['stable'] else 'NO'} (final/min ≤ {max(v['ratio']):.2f})"
                                 for n, v in results["stability"].items()) + ".")
    if results.get("adaptation"):
        lines += ["", "What adaptation does (test-task query loss before → after, paired over test tasks; "
                  "pooled+fine-tune's before is the standalone model):", "", *_format_adaptation(results["adaptation"]),
                  ""]
    lines.append(f"Adaptation ({results['config']['maml']['inner_steps']} inner steps on {t['support_windows']} "
                 f"windows of one shot): {t['adaptation_ms']:.1f} ms; single-window inference: "
                 f"{t['inference_ms']:.2f} ms ({t['device']}).")
    return "\n".join(lines)

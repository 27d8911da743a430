"""`exolab bci`: motor-imagery decoding evaluated within- and cross-subject, then the EEG-driven robot demo.

Data: `--data DIR` holding BCI Competition IV 2a (see `tasks.eeg.DATA_HELP`) or PhysioNet EEGMMIDB
(`S###R##.edf`, see `tasks.eegmmidb`), or the embedded synthetic generator (`tasks.eeg_synth`). Trials are
band-passed and notched per window, zero-phase (`tasks.eeg_preprocess`); each fold is standardised with its
own training trials. The field's baselines and permutation chance run first on every protocol
(`exolab.bci_baselines`); `--decoders none` runs only them. For every protocol × decoder × optimiser ×
learning rate: training curves, best-on-validation parameters, test accuracy / macro F1 / Cohen's κ per
fold, confusion matrix; McNemar's test on the same test trials between every pair of decoders trained alike
and every pair of optimiser/lr settings of one decoder.

Protocols: within (BCI IV 2a: session T → E; EEGMMIDB: runs 4–10 → 12, 14), cross (leave-one-subject-out,
validation on another subject), cv5 (MOABB's 5-fold CV over a subject's trials), and the study's own,
labelled: study_within (80/20 trial split per subject, test = validation; the study reports the best
subject) and study_pooled (all but the last subject pooled 80/20, plus that subject held out).

Writes to `out`: baselines.md/.csv/.json, results.csv (one row per fold), results.md (mean ± SD over folds), mcnemar.md,
summary.json, curves_<protocol>.png, confusion_<protocol>.png, and (with the demo) demo_path.png,
demo.json. Checkpoints under out/checkpoints make a rerun resume (a finished configuration is not
retrained).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import pathlib
import time
import zlib
from typing import Literal

import jax
import numpy as np

from exolab.progress import Progress
from learners import classification_metrics as CM
from learners import eeg_train as ET
from learners.export import atomic_write, jsonable
from learners.networks.eeg_decoders import NAMES as DECODERS
from tasks import eeg as EEG
from tasks import eeg_preprocess as PP
from tasks import eeg_splits as SP
from tasks import eeg_synth
from tasks import eegmmidb as EMI

PROTOCOLS = ("within", "cross", "cv5", *SP.STUDY_PROTOCOLS)
WINDOWS = {"full": EEG.WINDOW_FULL_S, "mi": EEG.WINDOW_MI_S}


@dataclasses.dataclass(frozen=True)
class Source:
    """What the loaded trials are: a name for tables, sampling rate, line frequency, electrode graph."""

    name: str
    fs: float
    line_hz: float
    adjacency: np.ndarray
    by_run: bool  # within-subject splits by run (EEGMMIDB) rather than by session
    classes: tuple[str, ...] = EEG.CLASSES  # class names 0..3


@dataclasses.dataclass(frozen=True)
class BCIJob:
    """`exolab bci`: motor-imagery decoders within- and cross-subject, then the EEG-driven robot demo."""

    data: str | None = None
    """folder with A01T.gdf … A09E.gdf (or the .npz port) and A0xE.mat labels, or with EEGMMIDB's S###R##.edf (imagery
    runs 4, 6, 8, 10, 12, 14); None: the synthetic generator"""
    subjects: int | None = None  # the first N subjects (None: 9, or all in an EEGMMIDB folder)
    channels: Literal["2a", "all"] = "2a"  # EEGMMIDB: BCI IV 2a's 22 electrodes or all 64
    fs: float | None = None  # EEGMMIDB: resample to this rate, e.g. 250 (None: 160 Hz; 128 Hz runs are resampled to it)
    baselines: bool = True  # CSP + LDA, tangent space + logistic regression and permutation chance
    permutations: int = 100  # label permutations for the chance level (0: none)
    window: Literal["full", "mi"] = "full"  # full: the study's 6 s from trial start; mi: 2–6 s
    decoders: tuple[str, ...] = DECODERS  # decoders to train (none: the baselines only)
    protocols: tuple[str, ...] = ("within", "cross")
    """within, cross, cv5 (MOABB's 5-fold), study_within, study_pooled (the study's)"""
    optimizers: tuple[str, ...] = ("adam",)  # adam, radam
    lrs: tuple[float, ...] = (1e-3,)  # learning rates
    epochs: int = 300  # epochs per training
    batch: int = 64  # minibatch size
    keep_rejected: bool = False  # keep the trials the experts marked as artefacts
    seed: int = 0  # PRNG seed and synthetic-data seed
    fold_mode: Literal["vmap", "loop"] | None = None
    """train the folds as one vmapped program or one after another (None: vmap on an accelerator, loop on CPU)"""
    epoch_mode: Literal["scan", "host"] | None = None
    """an epoch's minibatches as one jitted scan or one call each (None: scan for cnn_lstm on an accelerator, else
    host; same result)"""
    demo: bool = True  # the EEG-driven robot demo after the decoders
    demo_trials: int = 12  # decoded trials the demo drives the robot with

    def __post_init__(self):
        object.__setattr__(self, "decoders", tuple(d for d in self.decoders if d != "none"))  # none: baselines only
        bad = [d for d in self.decoders if d not in DECODERS]
        if bad:
            raise ValueError(f"unknown decoder(s) {bad}; choose from {', '.join(DECODERS)}")
        bad = [p for p in self.protocols if p not in PROTOCOLS]
        if bad:
            raise ValueError(f"unknown protocol(s) {bad}; choose from {', '.join(PROTOCOLS)}")
        if self.window not in WINDOWS:
            raise ValueError(f"window must be one of {tuple(WINDOWS)}, got {self.window!r}")
        if self.subjects is not None and self.subjects < 1:
            raise ValueError(f"subjects must be ≥ 1, got {self.subjects}")
        if (self.subjects or 0) > 9 and not (self.data and EMI.is_eegmmidb(self.data)):
            raise ValueError(f"subjects must be 1..9 (BCI IV 2a has 9), got {self.subjects}")
        if "cross" in self.protocols and self.subjects is not None and self.subjects < 3:
            raise ValueError("the cross-subject protocol needs ≥ 3 subjects (train, validation, test)")
        if self.channels not in ("2a", "all"):
            raise ValueError(f"channels must be '2a' or 'all', got {self.channels!r}")
        for o in self.optimizers:
            ET.TrainConfig(optimizer=o)  # validates


def load_trials(job: BCIJob, progress: Progress | None = None) -> tuple[EEG.Trials, Source]:
    """The job's trials (µV, unfiltered) and what they are. EEGMMIDB: cue onset to + 4 s, imagery runs."""
    if job.data and EMI.is_eegmmidb(job.data):
        ids = EMI.subject_ids(job.data)[: job.subjects]
        t = EMI.load(job.data, ids, channels=job.channels, fs=job.fs)
        names = EEG.EEG_CHANNELS if job.channels == "2a" else EMI.read_run(
            EMI.files(job.data)[ids[0], EMI.IMAGERY_RUNS[0]], "all").ch_names
        return t, Source(f"EEGMMIDB ({job.data}, {len(ids)} subjects, {job.channels} channels)",
                         job.fs or EMI.FS_HZ, EMI.LINE_HZ, EEG.adjacency() if job.channels == "2a"
                         else EMI.adjacency(names), by_run=True, classes=EMI.CLASSES)
    parts = []
    n = job.subjects or 9
    todo = [(s, ss) for s in range(1, n + 1) for ss in (0, 1)]
    bar = progress("EEG sessions", len(todo), "session") if progress else None
    for i, (s, ss) in enumerate(todo):
        rec = (EEG.load_bciiv2a(job.data, s, ss) if job.data else eeg_synth.recording(job.seed, s, ss))
        parts.append(EEG.trials(rec, WINDOWS[job.window], exclude_rejected=not job.keep_rejected))
        if bar:
            bar.update(i + 1)
    if bar:
        bar.close()
    name = f"BCI IV 2a ({job.data})" if job.data else f"the synthetic generator (seed {job.seed})"
    return EEG.Trials.concat(parts), Source(name, EEG.FS_HZ, PP.NOTCH_HZ, EEG.adjacency(), by_run=False)


def folds_for(protocol: str, t: EEG.Trials, seed: int, by_run: bool = False) -> list[SP.Fold]:
    """The protocol's folds; the leakage-proof ones are checked (`SP.check_no_leakage`), the study's are not
    (their test trials are their validation trials by design)."""
    within = SP.within_subject_by_run if by_run else SP.within_subject
    make = {"within": within, "cross": SP.leave_one_subject_out, "cv5": SP.five_fold,
            "study_within": SP.study_within, "study_pooled": SP.study_pooled}[protocol]
    folds = make(t) if protocol == "cross" else make(t, seed=seed)
    if protocol not in SP.STUDY_PROTOCOLS:
        SP.check_no_leakage(t, folds, cross_subject=protocol == "cross", by_run=by_run and protocol == "within")
    return folds


def write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write(path, buf.getvalue().encode())


def results_table(rows: list[dict], source: str) -> str:
    """results.md: one row per (protocol, decoder, optimiser, lr), mean ± SD (numpy's std) over its folds and each
    fold's accuracy (a subject, for within and cross)."""
    lines = [f"Test-set metrics on {source}, mean ± SD over folds (within: one fold per subject, trained and "
             "validated on the earlier session or runs, tested on the later; cross: leave-one-subject-out; cv5: "
             "5-fold CV over a subject's trials; study_*: the study's protocols, test = validation trials). "
             "Chance = 25 %, κ = 0; the baselines and permutation chance are in baselines.md.", "",
             "| protocol | decoder | optimiser | lr | accuracy (%) | macro F1 | κ | best epoch | per fold (%) |",
             "|---|---|---|---|---|---|---|---|---|"]
    key = lambda r: (r["protocol"], r["decoder"], r["optimizer"], r["lr"])  # noqa: E731
    for k, grp in itertools.groupby(sorted(rows, key=key), key=key):
        g = list(grp)
        m = {c: np.array([r[c] for r in g]) for c in ("accuracy", "macro_f1", "kappa", "best_epoch")}
        lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {k[3]:g} | {100 * m['accuracy'].mean():.1f} ± "
                     f"{100 * m['accuracy'].std():.1f} | {m['macro_f1'].mean():.3f} | {m['kappa'].mean():.3f} ± "
                     f"{m['kappa'].std():.3f} | {m['best_epoch'].mean():.0f} | "
                     + ", ".join(f"{r['fold']} {100 * r['accuracy']:.1f}" for r in g) + " |")
    return "\n".join(lines) + "\n"


def _label(decoder: str, opt: str, lr: float) -> str:
    return f"{decoder} {opt} {lr:g}"


def mcnemar_table(preds: dict, y_test: dict) -> tuple[str, list[dict]]:
    """McNemar's test (χ² with continuity correction, and the exact binomial p) on a protocol's pooled test
    trials between every pair of runs that differ in one
    respect: two decoders trained the same way, or one decoder trained with two optimiser/lr settings.

    preds: {(protocol, decoder, optimiser, lr): (n_test,) predicted classes}; y_test: {protocol: (n_test,)}.
    """
    out, lines = [], ["| protocol | A | B | A right, B wrong | A wrong, B right | χ² (corrected) | p (χ²) | "
                      "p (exact) |", "|---|---|---|---|---|---|---|---|"]
    for p in sorted({k[0] for k in preds}):
        runs = sorted(k[1:] for k in preds if k[0] == p)
        for a, b in itertools.combinations(runs, 2):
            if a[0] != b[0] and a[1:] != b[1:]:  # differ in decoder *and* training: not one comparison
                continue
            r = CM.mcnemar(y_test[p], preds[(p, *a)], preds[(p, *b)])
            out.append({"protocol": p, "a": dict(zip(("decoder", "optimizer", "lr"), a, strict=True)),
                        "b": dict(zip(("decoder", "optimizer", "lr"), b, strict=True)), **r})
            lines.append(f"| {p} | {_label(*a)} | {_label(*b)} | {r['a_only']} | {r['b_only']} | "
                         f"{r['chi2']:.2f} | {r['p_chi2']:.3g} | {r['p']:.3g} |")
    return "\n".join(lines) + "\n", out


def run(job: BCIJob, out: pathlib.Path, progress: Progress | None = None) -> dict:
    """The whole job into `out`; `progress` also turns on the trainers' own bars."""
    from exolab import bci_plots

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    t, src = load_trials(job, progress)
    print(f"{len(t)} trials of {len(np.unique(t.subject))} subjects from {src.name}"
          + ("" if src.by_run else f", rejected trials {'kept' if job.keep_rejected else 'excluded'}, "
             f"window {WINDOWS[job.window]} s"))
    protocol_folds = {p: folds_for(p, t, job.seed, src.by_run) for p in job.protocols}
    if job.baselines:
        from exolab import bci_baselines

        bci_baselines.run(t, src.fs, protocol_folds, out, job.permutations, job.seed, src.classes)
        print("baselines:\n" + (out / "baselines.md").read_text())
    x = PP.filter_trials(t.x, fs=src.fs, notch=src.line_hz)
    source = src.name
    rows, preds, y_test, fitted_all, confusions = [], {}, {}, {}, {}
    key = jax.random.PRNGKey(job.seed)
    for protocol in job.protocols if job.decoders else ():
        folds = protocol_folds[protocol]
        st = SP.stack(folds, job.batch)
        test_idx = np.concatenate([f.test for f in folds])
        y_test[protocol] = t.y[test_idx]
        for name, opt, lr in itertools.product(job.decoders, job.optimizers, job.lrs):
            cfg = ET.TrainConfig(optimizer=opt, lr=lr, epochs=job.epochs, batch=job.batch)
            tag = f"{protocol}_{name}_{opt}_{lr:g}"
            fitted = ET.fit(name, x, t.y, st, cfg, jax.random.fold_in(key, zlib.crc32(tag.encode()) % 2**31),
                            fold_mode=job.fold_mode, epoch_mode=job.epoch_mode,
                            checkpoint_dir=out / "checkpoints" / tag, progress=progress is not None,
                            adjacency=src.adjacency)
            pred = ET.predict(fitted, x, st["test"], cfg)
            pooled = []
            for i, f in enumerate(folds):
                p_i = pred[i][st["test_mask"][i]]
                pooled.append(p_i)
                rows.append({"protocol": protocol, "decoder": name, "optimizer": opt, "lr": lr, "fold": f.name,
                             **CM.summary(t.y[f.test], p_i, 4), "best_epoch": int(fitted.best_epoch[i]),
                             "n_train": int(f.train.size), "n_val": int(f.val.size), "n_test": int(f.test.size)})
            preds[(protocol, name, opt, lr)] = np.concatenate(pooled)
            confusions[(protocol, name, opt, lr)] = CM.confusion(y_test[protocol], preds[(protocol, name, opt, lr)], 4)
            fitted_all[(protocol, name, opt, lr)] = (fitted, cfg, folds)
            acc = np.mean([r["accuracy"] for r in rows[-len(folds):]])
            print(f"  {protocol:6s} {name:8s} {opt:5s} lr={lr:g}: test accuracy {100 * acc:.1f} %")
            write_csv(out / "results.csv", rows)  # after every configuration: a long sweep shows progress
            atomic_write(out / "results.md", results_table(rows, source).encode())
    table = results_table(rows, source)
    mc_md, mc_rows = mcnemar_table(preds, y_test)
    atomic_write(out / "mcnemar.md", mc_md.encode())
    for protocol in job.protocols if rows else ():
        sel = {k[1:]: v for k, v in fitted_all.items() if k[0] == protocol}
        bci_plots.curves(out / f"curves_{protocol}.png", {k: v[0].curves for k, v in sel.items()}, protocol)
        bci_plots.confusions(out / f"confusion_{protocol}.png", {
            "{}\n{} {:g}".format(*k[1:]): v for k, v in confusions.items() if k[0] == protocol}, protocol, src.classes)
    summary = {"job": dataclasses.asdict(job), "n_trials": len(t), "results": rows, "mcnemar": mc_rows,
               "confusion": {"/".join(map(str, k)): v for k, v in confusions.items()}}
    print("\n" + table + "\nMcNemar's test (pooled test trials):\n" + mc_md)
    if job.demo and rows and not src.by_run:  # the demo's window decoder filters 250 Hz, 50 Hz-notched windows
        from exolab import bci_demo

        protocol = "within" if "within" in job.protocols else job.protocols[0]
        best = max((k for k in fitted_all if k[0] == protocol),
                   key=lambda k: np.mean([r["accuracy"] for r in rows if (r["protocol"], r["decoder"],
                                                                         r["optimizer"], r["lr"]) == k]))
        fitted, cfg, folds = fitted_all[best]
        summary["demo"] = bci_demo.run(fitted, 0, t.select(folds[0].test[: job.demo_trials]), out)
    summary["wall_s"] = time.perf_counter() - t0
    atomic_write(out / "summary.json", json.dumps(jsonable(summary), indent=1).encode())
    print(f"wrote {out} in {summary['wall_s']:.0f} s")
    return summary

"""The field's baselines (CSP + LDA, tangent space + logistic regression) and permutation chance on every
protocol of an `exolab bci` job, in one table with the decoders' units (accuracy %, Cohen's κ).

Trials are band-passed 8–32 Hz (zero-phase, each trial on its own) before the pipelines. Leakage-proof
protocols fit on training + validation trials (the baselines select nothing); the study's protocols, whose
test trials are the validation trials, fit on the training trials only. Chance: TS + LR refitted on
training labels shuffled within each (subject, run) — the null keeps which pair of classes a run holds —
`n_perm` times; p = (1 + #{null mean ≥ observed mean}) / (1 + n_perm), per method and report.

Writes baselines.csv (one row per fold and method), baselines.md, baselines.json (null distributions,
pooled confusion matrices).
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from learners import classification_metrics as CM
from learners import eeg_baselines as EB
from learners.export import atomic_write, jsonable
from tasks import eeg_preprocess as PP
from tasks import eeg_splits as SP
from tasks.eeg import Trials

BAND_HZ = (8.0, 32.0)


def report_of(protocol: str, fold: SP.Fold) -> str:
    """The row a fold is averaged into: the study's pooled protocol reports its two folds apart."""
    return f"{protocol}: {fold.name}" if protocol == "study_pooled" else protocol


def unit_of(fold: SP.Fold) -> str:
    """The per-subject column of a fold ('S3' for 'S3' and 'S3 k2')."""
    return fold.name.split(" ")[0] if fold.name.startswith("S") else fold.name


def run(t: Trials, fs: float, protocol_folds: dict, out: pathlib.Path, n_perm: int = 100, seed: int = 0,
        classes=None) -> list[dict]:
    """protocol_folds: {protocol: [Fold]} → rows (protocol, report, method, fold, accuracy, kappa, …);
    with `classes` (names 0..3) also confusion_baselines.png."""
    x = PP.filter_trials(t.x, fs=fs, band=BAND_HZ, notch=None)
    groups = t.subject * 1000 + t.session
    rows, nulls, confusions = [], {}, {}
    for protocol, folds in protocol_folds.items():
        study = protocol in SP.STUDY_PROTOCOLS
        by_report: dict[str, list] = {}
        for f in folds:
            by_report.setdefault(report_of(protocol, f), []).append(f)
        for report, fs_ in by_report.items():
            splits = [(f.train if study else np.union1d(f.train, f.val), f.test) for f in fs_]
            null = EB.permutation_null("ts_lr", x, t.y, splits, groups, n_perm, seed) if n_perm else np.array([])
            nulls[report] = null
            for name in EB.NAMES:
                preds = EB.evaluate(name, x, t.y, splits)
                accs = [float(np.mean(p == t.y[f.test])) for p, f in zip(preds, fs_, strict=True)]
                p_value = EB.permutation_p(float(np.mean(accs)), null) if n_perm else float("nan")
                confusions[f"{report}/{name}"] = CM.confusion(t.y[np.concatenate([f.test for f in fs_])],
                                                              np.concatenate(preds), 4)
                for f, p in zip(fs_, preds, strict=True):
                    rows.append({"protocol": protocol, "report": report, "method": name, "fold": f.name,
                                 "unit": unit_of(f), **CM.summary(t.y[f.test], p, 4), "p_perm": p_value,
                                 "n_train": len(f.train if study else np.union1d(f.train, f.val)),
                                 "n_test": int(f.test.size)})
    _write(out, rows, nulls, confusions, n_perm)
    if classes is not None:
        plot_confusions(out, classes)
    return rows


def plot_confusions(out: pathlib.Path, classes) -> None:
    """confusion_baselines.png from out/baselines.json: one panel per report and method."""
    from exolab import bci_plots

    mats = json.loads((out / "baselines.json").read_text())["confusion"]
    keys = {k: k.rsplit("/", 1) for k in mats}  # "<report>/<method>"; a report may hold a "/" ("pooled 80/20")
    bci_plots.confusions(out / "confusion_baselines.png", {
        f"{keys[k][0]}\n{EB.LABELS[keys[k][1]]}": np.array(v) for k, v in mats.items()}, "", classes)


def table(rows: list[dict], nulls: dict, n_perm: int) -> str:
    """Markdown: per report, chance then each method; accuracy mean ± SD over folds, κ, best unit, units."""
    units = sorted({r["unit"] for r in rows}, key=lambda u: (len(u), u))
    lines = [f"| protocol | method | accuracy (%) | κ | best subject (%) | p (permutation, n = {n_perm}) | "
             + " | ".join(units) + " |", "|---" * (6 + len(units)) + "|"]
    for report in dict.fromkeys(r["report"] for r in rows):
        null = nulls.get(report, np.array([]))
        if null.size:
            lines.append(f"| {report} | chance (TS + LR, shuffled labels) | {100 * null.mean():.1f} ± "
                         f"{100 * null.std():.1f} | — | — | — |" + " |" * len(units))
        for name in EB.NAMES:
            g = [r for r in rows if r["report"] == report and r["method"] == name]
            acc = np.array([r["accuracy"] for r in g])
            kap = np.array([r["kappa"] for r in g])
            per = {u: np.mean([r["accuracy"] for r in g if r["unit"] == u]) for u in {r["unit"] for r in g}}
            cells = [f"{100 * per[u]:.1f}" if u in per else "" for u in units]
            lines.append(f"| {report} | {EB.LABELS[name]} | {100 * acc.mean():.1f} ± {100 * acc.std():.1f} | "
                         f"{kap.mean():.2f} ± {kap.std():.2f} | {100 * max(per.values()):.1f} | "
                         f"{g[0]['p_perm']:.3g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _write(out: pathlib.Path, rows, nulls, confusions, n_perm) -> None:
    from exolab.bci import write_csv

    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "baselines.csv", rows)
    atomic_write(out / "baselines.md", table(rows, nulls, n_perm).encode())
    atomic_write(out / "baselines.json", json.dumps(jsonable({"null_accuracy": nulls, "confusion": confusions}),
                                                    indent=1).encode())

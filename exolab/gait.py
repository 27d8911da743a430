"""The gait-phase detection study (S5): train the thesis's LSTM on synthetic and on real walks, test across
recordings and subjects, score heel-strike detection, and drive the two stimulator nodes from the stream.

Experiments (each trains one model and tests it on recordings it never saw):
- "synthetic": walks of `train_walks` synthetic subjects → walks of `test_walks` other subjects, and (with
  data) gaitmap's real two-foot walk (sim-to-real);
- "gaitmap/bout1", "gaitmap/bout2": the real walk's two 20 m bouts, one for training, the other for testing;
- "mobgap/001", "mobgap/002": the lower-back variant (one sensor: 3 axes + magnitude = 4 features), tested
  on the other subject.
Real experiments run when `data` holds the shared folders. All recordings are resampled to `fs`.
Writes results.csv / results.md, confusion matrices, a trace plot per experiment (acceleration, true and
predicted class, reference and detected heel strikes, like the thesis's Figures 21–22), the detection-delay
histogram, the optional units sweep (the thesis's Figure 9), the stimulation demo and summary.json.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import pathlib
import time

import jax
import numpy as np

from bridge import stim
from exolab.progress import Progress
from learners import event_detection, export, gait_train
from learners.classification_metrics import confusion
from learners.export import atomic_write, jsonable
from tasks import gait, gait_synth


@dataclasses.dataclass(frozen=True)
class GaitJob:
    """`exolab gait`: the thesis's gait-phase LSTM on synthetic and real walks, heel strikes, stimulation."""

    data: str | None = None
    """folder holding gaitmap_feet/ and mobgap_lab/ (e.g. ../shared/data); None: synthetic walks only"""
    fs: float = 100.0  # sampling rate every recording is resampled to, Hz
    window: int = 40  # samples per LSTM window
    train_walks: int = 6  # synthetic training walks, one subject each
    test_walks: int = 3  # synthetic test walks of other subjects
    walk_s: float = 90.0  # length of each synthetic walk, s
    severity: float = 0.5  # Parkinsonian gait severity of the synthetic walks, 0 = healthy … 1
    epochs: int = 15  # training epochs
    units: int = 54  # LSTM units (the thesis's)
    sweep_units: tuple[int, ...] = ()
    """also train these unit counts on synthetic → synthetic, e.g. 8,16,32,54,96 (the thesis's Figure 9)"""
    train_hop: int = 2  # windows every 2nd sample for the synthetic training set (halves its cost)
    min_hold: int = 2  # samples a new class must hold before a switch counts as a heel strike
    tol_s: float = 0.05  # heel strikes within this many seconds of the reference count as detected
    stim: bool = True  # the stimulation demo: the decisions streamed to two simulated stimulator nodes over TCP
    seed: int = 0  # PRNG and synthetic-data seed

    def __post_init__(self):
        if self.train_walks < 1 or self.test_walks < 1:
            raise ValueError("train_walks and test_walks must be ≥ 1")
        if self.window < 2:
            raise ValueError(f"window must be ≥ 2 samples, got {self.window}")


@dataclasses.dataclass
class Experiment:
    name: str
    train: list
    tests: list
    hop: int = 1


def _experiments(job: GaitJob) -> list[Experiment]:
    if job.data is not None:
        root = pathlib.Path(job.data)
        if not (root / "gaitmap_feet").exists() and not (root / "mobgap_lab").exists():
            raise FileNotFoundError(f"{root} holds neither gaitmap_feet/ nor mobgap_lab/; {gait.DATA_HELP}")
    synth_train = [gait_synth.walk(job.seed * 1000 + i, i, job.walk_s, job.severity, job.fs)
                   for i in range(job.train_walks)]
    synth_test = [gait_synth.walk(job.seed * 1000 + 500 + i, 100 + i, job.walk_s, job.severity, job.fs)
                  for i in range(job.test_walks)]
    exps = [Experiment("synthetic", synth_train, synth_test, job.train_hop)]
    if job.data is None:
        return exps
    root = pathlib.Path(job.data)
    if (root / "gaitmap_feet").exists():
        b1, b2 = gait.split_bouts(gait.resample(gait.load_gaitmap(root / "gaitmap_feet"), job.fs))
        exps[0].tests = synth_test + [b1, b2]
        exps += [Experiment("gaitmap/bout1", [b1], [b2]), Experiment("gaitmap/bout2", [b2], [b1])]
    if (root / "mobgap_lab").exists():
        m = {s: [gait.resample(r, job.fs) for r in gait.load_mobgap(root / "mobgap_lab", s)] for s in ("001", "002")}
        exps += [Experiment("mobgap/001", m["001"], m["002"]), Experiment("mobgap/002", m["002"], m["001"])]
    return exps


def _windows(recs, scaler, window, hop):
    xs, ys = zip(*[gait.windows(scaler(gait.features(r.acc)), gait.labels(r), window, hop)[:2] for r in recs],
                 strict=True)
    return np.concatenate(xs), np.concatenate(ys)


def evaluate(fitted, scaler, rec, window: int, min_hold: int, tol_s: float) -> dict:
    """Classify every labelled sample of `rec` from its causal window; accuracy, confusion, event scores."""
    x, y, ends = gait.windows(scaler(gait.features(rec.acc)), gait.labels(rec), window, 1)
    pred = gait_train.predict(fitted, x)
    stream = np.full(rec.n_samples, -1, np.int64)
    stream[ends] = pred
    ev = event_detection.scores(stream, rec.heel_strikes, rec.sides, rec.fs, tol_s, min_hold,
                                span=(int(rec.bouts[:, 0].min()), int(rec.bouts[:, 1].max())))
    return {"accuracy": float(np.mean(pred == y)), "confusion": confusion(y, pred, 2), "events": ev,
            "stream": stream, "n_windows": int(len(y))}


def _fit(exp: Experiment, job: GaitJob, units: int, key):
    scaler = gait.Rescaler.fit(np.concatenate([gait.features(r.acc) for r in exp.train]))
    x, y = _windows(exp.train, scaler, job.window, exp.hop)
    cfg = gait_train.GaitTrainConfig(units=units, epochs=job.epochs)
    return gait_train.fit(x, y, cfg, key, desc=f"{exp.name} ({units} units)"), scaler, len(y)


def _row(exp_name, test_name, units, n_train, r, fitted, sweep: bool = False) -> dict:
    ev = r["events"]
    return {"train": exp_name, "test": test_name, "units": units, "sweep": sweep, "n_train": n_train,
            "val_acc": float(fitted.curves["val_acc"][fitted.best_epoch]),
            "n_test": r["n_windows"], "accuracy": r["accuracy"], "precision": ev["precision"],
            "recall": ev["recall"], "f1": ev["f1"], "median_delay_ms": ev["median_delay_ms"],
            "n_heel_strikes": ev["n_reference"], "n_detected": ev["n_detected"]}


def _write_tables(out: pathlib.Path, rows: list[dict], job: GaitJob):
    if not rows:
        return
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write(out / "results.csv", buf.getvalue().encode())
    lines = [f"Gait-phase LSTM ({job.units} units, window {job.window} at {job.fs:g} Hz, {job.epochs} epochs). "
             f"Heel strikes: switches of the class stream (debounced over {job.min_hold} samples) within "
             f"±{job.tol_s * 1000:.0f} ms of the reference. Validation: the last 20 % of the training "
             "recordings' windows (same recordings, same subjects).", "",
             "| trained on | validation accuracy (%) | tested on | accuracy (%) | precision | recall | F1 | "
             "median delay (ms) | heel strikes |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["sweep"]:
            continue
        lines.append(f"| {r['train']} | {100 * r['val_acc']:.1f} | {r['test']} | {100 * r['accuracy']:.1f} | "
                     f"{r['precision']:.2f} | {r['recall']:.2f} | {r['f1']:.2f} | {r['median_delay_ms']:.0f} | "
                     f"{r['n_heel_strikes']} |")
    sweep = [r for r in rows if r["sweep"]]
    if sweep:
        lines += ["", "Units sweep (synthetic test walks, mean):", "", "| LSTM units | accuracy (%) | heel-strike F1 |",
                  "|---|---|---|"]
        for u in sorted({r["units"] for r in sweep}):
            mine = [r for r in sweep if r["units"] == u]
            lines.append(f"| {u} | {100 * np.mean([r['accuracy'] for r in mine]):.1f} | "
                         f"{np.mean([r['f1'] for r in mine]):.2f} |")
    atomic_write(out / "results.md", ("\n".join(lines) + "\n").encode())


def export_model(path: pathlib.Path, fitted, scaler, job: GaitJob) -> pathlib.Path:
    """`jax.export` of raw features (B, window, 8) → logits (B, 2), the rescaling included (manifest has it)."""
    logits = gait_train.logits_fn(fitted)
    lo, span = scaler.lo, np.where(scaler.hi > scaler.lo, scaler.hi - scaler.lo, 1.0)
    fn = lambda w: logits(fitted.params, (2.0 * (w - lo) / span - 1.0)[None])[0]  # noqa: E731
    example = np.zeros((job.window, len(lo)), np.float32)
    return export.save(path, fn, example, {
        "network": {"kind": "GaitLSTM", "units": fitted.units, "window": job.window, "classes": 2},
        "input_normalisation": {"kind": "minmax to [-1, 1]", "lo": scaler.lo, "hi": scaler.hi},
        "input": {"shape": ["batch", job.window, len(lo)], "dtype": "float32",
                  "features": "left acc x,y,z, right acc x,y,z (m/s²), |left acc|, |right acc|"},
        "output": "logits (B, 2): class 0 = node 1 (left leg) stimulates, class 1 = node 2 (right leg)",
        "sample_hz": job.fs, "window_samples": job.window})


def stim_demo(stream: np.ndarray, rec) -> dict:
    """Stream the decisions (T,) on `rec` through the parent to two simulated child nodes over TCP; check each
    node got exactly the schedule's on/off changes."""
    nodes = [stim.ChildNode(), stim.ChildNode()]
    parent = stim.Parent((nodes[0].port, nodes[1].port), keepalive_s=np.inf)
    for c in stream:
        parent.update(int(c))
    parent.close()
    deadline = time.monotonic() + 5.0
    want = stim.node_states(stream)
    expected = [1 + int(np.sum(np.diff(want[:, n].astype(int)) != 0)) for n in range(2)]  # first send + changes
    while time.monotonic() < deadline and any(len(n.commands()) < e + 1 for n, e in zip(nodes, expected,
                                                                                          strict=True)):
        time.sleep(0.01)
    received = [[c.on for c in n.commands()][:-1] for n in nodes]  # the last is the closing "off"
    for n in nodes:
        n.close()
    pulses = stim.schedule(stream, rec.fs)
    ok = all(np.array_equal(np.r_[want[:1, n], want[1:, n][np.diff(want[:, n].astype(int)) != 0]], received[n])
             for n in range(2))
    return {"recording": rec.name, "commands": [len(r) for r in received], "pulses": [len(p) for p in pulses],
            "matches_schedule": bool(ok), "stream": stream, "pulse_times": pulses}


def run(job: GaitJob, out: pathlib.Path, progress: Progress | None = None) -> dict:
    """Every experiment, the units sweep and the stimulation demo into `out`; returns the summary."""
    from exolab import gait_plots

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    exps = _experiments(job)
    rows, traces, sweep = [], [], []
    key = jax.random.PRNGKey(job.seed)
    bar = progress("gait experiments", len(exps) + len(job.sweep_units), "training") if progress else None
    for i, exp in enumerate(exps):
        fitted, scaler, n_train = _fit(exp, job, job.units, jax.random.fold_in(key, i))
        if i == 0:
            export_model(out / "model", fitted, scaler, job)
        conf = np.zeros((2, 2), np.int64)
        for rec in exp.tests:
            r = evaluate(fitted, scaler, rec, job.window, job.min_hold, job.tol_s)
            conf += r["confusion"]
            rows.append(_row(exp.name, rec.name, job.units, n_train, r, fitted))
            traces.append((exp.name, rec, r))
        gait_plots.confusion(out / f"confusion_{_slug(exp.name)}.png", conf, exp.name)
        gait_plots.curves(out / f"curves_{_slug(exp.name)}.png", fitted.curves, exp.name)
        _write_tables(out, rows, job)
        if bar:
            bar.update(i + 1, exp.name)
    for j, units in enumerate(job.sweep_units):
        if bar:
            bar.update(len(exps) + j, f"units sweep: {units}")
        exp = exps[0]
        fitted, scaler, n_train = _fit(exp, job, int(units), jax.random.fold_in(key, 1000 + int(units)))
        for rec in exp.tests:
            if rec.name.startswith("synthetic"):
                r = evaluate(fitted, scaler, rec, job.window, job.min_hold, job.tol_s)
                sweep.append(_row(exp.name, rec.name, int(units), n_train, r, fitted, sweep=True))
    if bar:
        bar.update(len(exps) + len(job.sweep_units))
        bar.close()
    if sweep:
        gait_plots.units_sweep(out / "units_sweep.png", sweep)
        rows += sweep
        _write_tables(out, rows, job)
    for exp_name, rec, r in _pick_traces(traces):
        gait_plots.trace(out / f"trace_{_slug(exp_name)}.png", rec, r, f"trained on {exp_name}, tested on {rec.name}",
                         job.min_hold)
    gait_plots.delays(out / "delays.png", traces)
    summary = {"job": dataclasses.asdict(job), "results": rows}
    if job.stim:
        _, rec, r = traces[0]  # the first experiment's first test recording
        d = stim_demo(r["stream"], rec)
        gait_plots.stimulation(out / "stimulation.png", rec, d)
        summary["stim_demo"] = {k: v for k, v in d.items() if k not in ("stream", "pulse_times")}
    summary["wall_s"] = time.time() - t0
    atomic_write(out / "summary.json", json.dumps(jsonable(summary), indent=1).encode())
    return summary


def _pick_traces(traces):
    """One trace per experiment: its first test recording."""
    seen, out = set(), []
    for t in traces:
        if t[0] not in seen:
            seen.add(t[0])
            out.append(t)
    return out


def _slug(name: str) -> str:
    return name.replace("/", "_").replace(" ", "_")

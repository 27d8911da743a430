"""`exolab tune`: gradient-based controller tuning through the MJX simulator, as a batch job.

elbow1 — the admittance filter (M, D) and the feed-forward gain of the inverse-dynamics torque, tuned for
transparency (`tasks.transparency`) per payload and as functions of the payload mass, then the document's
test (control off / hand-tuned / tuned × 0 / 1.1 kg, 10 flexion-extensions) on the full protocol.

exo3 — the PD gains Kp, Kd per joint, shared by the simulated users, tuned for the study's step-response
criteria (`tasks.step_response`), compared with the study's Kp = 32, Kd = 4.5.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
from collections.abc import Callable
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from exolab.progress import Progress
from learners import payload_classifier as PC
from learners import quantize as QZ
from learners import torque_predictor as TP
from learners.export import atomic_write, jsonable
from learners.tune import TuneConfig, TuneResult, tune
from mjx_models import elbow1 as E
from mjx_models import exo3 as X
from mjx_models.registry import load
from tasks import fmg as FMG
from tasks import step_response as S
from tasks import transparency as T

ROBOTS = ("elbow1", "exo3")


@dataclasses.dataclass(frozen=True)
class TuneJob:
    """`exolab tune`: controller parameters tuned by gradient descent through the MJX simulator."""

    robot: Literal["elbow1", "exo3"] = "elbow1"  # elbow1: admittance M, D and feed-forward gain; exo3: PD gains
    steps: int = 60  # optimiser steps per tuning
    lr: float = 0.1  # Adam learning rate
    tune_cycles: int = 2  # elbow1: flexion-extensions per tuning rollout (evaluation uses eval_cycles)
    eval_cycles: int = 10  # elbow1: flexion-extensions of the transparency test
    predictor_hidden: int = 16  # elbow1: LSTM units of the torque predictor
    seed: int = 0  # PRNG seed
    payloads_kg: tuple[float, ...] = (0.0, 1.1)  # the study's test conditions
    function_payloads_kg: tuple[float, ...] = (0.0, 0.55, 1.1)  # tuning M(m_p), D(m_p)
    users: tuple[tuple[float, float], ...] = ((155.0, 50.0), (165.0, 60.0), (172.0, 70.0), (180.0, 82.0),
                                             (190.0, 95.0))  # exo3: simulated users (height cm, mass kg)

    def __post_init__(self):
        if self.robot not in ROBOTS:
            raise ValueError(f"robot must be one of {ROBOTS}, got {self.robot!r}")


def _inv_softplus(y: float) -> float:
    return float(np.log(np.expm1(y)))


# -- elbow1 -------------------------------------------------------------------------------------------
def hand_tuned(payload_kg) -> tuple[E.AdmittanceParams, jax.Array]:
    """The document's M = 0.1 + 0.09·m_p, D = 0.01, with the inverse-dynamics torque fed forward (gain 1)."""
    return E.default_admittance(payload_kg), jnp.ones_like(jnp.asarray(payload_kg, jnp.float32))


def per_payload_params(raw) -> tuple[E.AdmittanceParams, jax.Array]:
    return E.AdmittanceParams(M=jax.nn.softplus(raw["M"]), D=jax.nn.softplus(raw["D"])), raw["ff"]


def function_params(raw, payload_kg) -> tuple[E.AdmittanceParams, jax.Array]:
    """M(m) = softplus(M0 + M1·m), D(m) = softplus(D0 + D1·m), feed-forward gain ff."""
    return (E.AdmittanceParams(M=jax.nn.softplus(raw["M0"] + raw["M1"] * payload_kg),
                               D=jax.nn.softplus(raw["D0"] + raw["D1"] * payload_kg)), raw["ff"])


def elbow_objective(robot, proto: T.Protocol, param_fn):
    """The tuning objective on elbow1: param_fn(raw, cond) -> (AdmittanceParams, feed-forward gain)."""
    def objective(raw, cond):
        prm, ff = param_fn(raw, cond)
        return T.objective(T.rollout(robot, prm, cond, proto, ff_gain=ff), proto)

    return objective


def tune_elbow(job: TuneJob, progress=None, header="elbow_int8.h") -> dict:
    """Both tunings, the torque predictor, the payload classifier, their int8 versions (C header at
    `header`) and the transparency test; returns the results dict."""
    robot = load("elbow1")
    proto = T.Protocol(cycles=job.tune_cycles)
    cfg = TuneConfig(steps=job.steps, lr=job.lr, chunk=max(1, min(10, job.steps)))
    hand = {"M": _inv_softplus(0.1), "D": _inv_softplus(0.01), "ff": 1.0}
    t0 = time.perf_counter()
    per = tune(elbow_objective(robot, proto, lambda r, c: per_payload_params(r)),
               {k: jnp.float32(v) for k, v in hand.items()}, T.conditions(job.payloads_kg),
               dataclasses.replace(cfg, per_condition=True), progress=_progress(progress, "per payload", cfg))
    t_per = time.perf_counter() - t0
    # start from the hand-tuned line: M(0) = 0.1, M(1.1) = 0.199
    raw_fn = {"M0": hand["M"], "M1": (_inv_softplus(0.199) - hand["M"]) / 1.1, "D0": hand["D"], "D1": 0.0, "ff": 1.0}
    t0 = time.perf_counter()
    fn = tune(elbow_objective(robot, proto, lambda r, c: function_params(r, c["payload_kg"])),
              {k: jnp.float32(v) for k, v in raw_fn.items()}, T.conditions(job.function_payloads_kg), cfg,
              progress=_progress(progress, "M(m_p), D(m_p)", cfg))
    t_fn = time.perf_counter() - t0

    predictor = train_predictor(robot, job)

    evp = T.Protocol(cycles=job.eval_cycles)
    payloads = jnp.asarray(job.payloads_kg, jnp.float32)

    lstm_ff = TP.feedforward(predictor["params"], predictor["scaler"])

    def evaluator(feedforward):
        @jax.jit
        def evaluate(prm, ff, on, m_hat):
            def one(m, mh, M, D, k):
                cond = {"payload_kg": m, "control_on": on, "payload_hat_kg": mh}
                return T.rollout(robot, E.AdmittanceParams(M=M, D=D), cond, evp, feedforward=feedforward, ff_gain=k)
            return jax.vmap(one)(payloads, m_hat, prm.M, prm.D, ff)
        return evaluate

    evaluate, evaluate_lstm = evaluator(None), evaluator(lstm_ff)

    per_prm, per_ff = per_payload_params(per.params)
    fn_prm, fn_ff = function_params(fn.params, payloads)
    ones = jnp.ones_like(payloads)
    sensing = payload_sensing(robot, job)
    int8 = quantise(predictor, sensing, predictor["test"], job, header)
    sensing = {k: v for k, v in sensing.items() if k != "data"}
    m_hat = jnp.asarray(sensing["estimated_kg"], jnp.float32)
    variants = {
        "control disabled": (*hand_tuned(payloads), 0.0),
        "hand-tuned, no feed-forward": (hand_tuned(payloads)[0], 0.0 * ones, 1.0),
        "hand-tuned (M = 0.1 + 0.09·m_p, D = 0.01)": (*hand_tuned(payloads), 1.0),
        "tuned per payload": (per_prm, per_ff, 1.0),
        "tuned M(m_p), D(m_p)": (fn_prm, fn_ff * ones, 1.0),
        "hand-tuned + LSTM predictor": (*hand_tuned(payloads), 1.0),
        "tuned per payload + LSTM predictor": (per_prm, per_ff, 1.0),
        "hand-tuned, FMG-classified payload": (*hand_tuned(m_hat), 1.0),
        "tuned M(m_p), D(m_p), FMG-classified payload": (*function_params(fn.params, m_hat)[:1], fn_ff * ones, 1.0),
    }
    rows, traces = [], {}
    for name, (prm, ff, on) in variants.items():
        believed = m_hat if "FMG" in name else payloads
        tr = jax.device_get((evaluate_lstm if "LSTM" in name else evaluate)(prm, ff, on, believed))
        traces[name] = tr
        rms = jax.vmap(T.transparency)(tr)
        for i, m in enumerate(job.payloads_kg):
            rows.append({"controller": name, "payload_kg": m, "believed_payload_kg": float(believed[i]),
                         "rms_interaction_nm": float(rms[i]),
                         "M": float(prm.M[i]), "D": float(prm.D[i]), "ff_gain": float(jnp.asarray(ff)[i]),
                         "diverged": bool(T.diverged(jax.tree.map(lambda x, i=i: x[i], tr)))})
    fn_raw = {k: float(v) for k, v in fn.params.items()}
    return {"robot": "elbow1", "job": dataclasses.asdict(job), "rows": rows,
            "tuning": {"per_payload": _history(per, t_per), "function": _history(fn, t_fn)},
            "function_of_payload": fn_raw, "predictor": predictor["report"],
            "predictor_curve": predictor["curve"],
            "payload_sensing": sensing, "int8": int8, "traces": traces, "dt": robot.dt,
            "period_s": evp.period_s}


def train_predictor(robot, job: TuneJob) -> dict:
    """The LSTM torque predictor, trained on inverse-dynamics streams of 5 payloads × 2 movement speeds and
    tested on 2 other payloads at a third speed; returns params, scaler and the report (RMSE vs holding)."""
    train = [s for period in (1.6, 2.6) for s in T.torque_streams(robot, (0.0, 0.4, 0.8, 1.2, 1.5),
                                                                    T.Protocol(cycles=3, period_s=period))]
    test = list(T.torque_streams(robot, (0.2, 1.1), T.Protocol(cycles=3, period_s=2.0)))
    scaler = TP.Scaler.fit(train)
    x, y, _ = TP.windows(train, scaler)
    params, history = TP.train(jax.random.PRNGKey(job.seed), x, y, hidden=job.predictor_hidden)
    x_te, _, s_te = TP.windows(test[1:], scaler)
    curve = {"tau_id": np.asarray(test[1][TP.LAGS + TP.HORIZON:]),
             "lstm": np.asarray(TP.predict(params, scaler, x_te, s_te))}
    report = {**TP.evaluate(params, scaler, test), "train_mse": history, "hidden": job.predictor_hidden,
              "scaler": dataclasses.asdict(scaler)}
    return {"params": params, "scaler": scaler, "report": report, "curve": curve, "test": test,
            "calibration_x": x[::20]}


def payload_sensing(robot, job: TuneJob) -> dict:
    """FMG payload classifier: 5-fold cross-validation over 10 simulated band donnings, then a model trained
    on all of them classifies the test payloads from a new donning (majority vote over its movements)."""
    key = jax.random.PRNGKey(job.seed + 1)
    x, y = FMG.dataset(robot, key, sessions=10)
    x = FMG.standardise(x)
    n = len(FMG.PAYLOAD_CLASSES_KG)
    cv = PC.cross_validate(jax.random.fold_in(key, 1), x, y, n, folds=5, epochs=80)
    params, _ = PC.train(jax.random.fold_in(key, 2), x.reshape(-1, x.shape[-1]), y.reshape(-1), n, epochs=80)
    payloads = (0.0,) + tuple(m for m in job.payloads_kg if m != 0.0)
    x_new, _ = FMG.dataset(robot, jax.random.fold_in(key, 3), sessions=1, payloads_kg=payloads)
    x_new = FMG.standardise(x_new)[0]  # (P, N, 9)
    votes = [int(np.bincount(PC.predict(params, xp), minlength=n).argmax()) for xp in x_new]
    est = dict(zip(payloads, (FMG.PAYLOAD_CLASSES_KG[v] for v in votes), strict=True))
    return {"classes_kg": list(FMG.PAYLOAD_CLASSES_KG), "fold_accuracy": cv["fold_accuracy"],
            "accuracy": cv["accuracy"], "vote_accuracy": cv["vote_accuracy"], "confusion": cv["confusion"].tolist(),
            "estimated_kg": [est[m] for m in job.payloads_kg], "data": (x, y)}


def quantise(predictor: dict, sensing: dict, test_streams, job: TuneJob, header) -> dict:
    """int8 post-training quantisation of both networks (calibrated on training data), accuracy before and
    after, and the C header. The classifier is retrained on donnings 0–7 and scored on 8–9 for this check."""
    x, y = sensing["data"]
    f = x.shape[-1]
    n = len(FMG.PAYLOAD_CLASSES_KG)
    params, _ = PC.train(jax.random.PRNGKey(job.seed + 5), x[:8].reshape(-1, f), y[:8].reshape(-1), n, epochs=80)
    params = [(np.asarray(w), np.asarray(b)) for w, b in params]
    x_cal = x[:8].reshape(-1, f)[::7]
    q_mlp = QZ.quantize_mlp(params, x_cal)
    x_te, y_te = x[8:].reshape(-1, f), y[8:].reshape(-1)
    acc_f = float(np.mean(np.argmax(QZ.mlp_float(params, x_te), -1) == y_te))
    acc_q = float(np.mean(np.argmax(QZ.mlp_int8(q_mlp, QZ.mlp_input(q_mlp, x_te)), -1) == y_te))
    sc = predictor["scaler"]
    p = {k: np.asarray(v) for k, v in predictor["params"].items()}
    q_lstm = QZ.quantize_lstm(p, predictor["calibration_x"])
    xw, yw, s_now = TP.windows(test_streams, sc)
    target = sc.unscale(s_now + yw)
    rmse = lambda pred: float(np.sqrt(np.mean((sc.unscale(s_now + pred) - target) ** 2)))  # noqa: E731
    path = QZ.write_c_header(header, {"payload": q_mlp, "torque": q_lstm})
    return {"classifier_accuracy_float": acc_f, "classifier_accuracy_int8": acc_q,
            "predictor_rmse_nm_float": rmse(QZ.lstm_float(p, xw)),
            "predictor_rmse_nm_int8": rmse(QZ.lstm_int8(q_lstm, xw)),
            "predictor_rmse_nm_hold": rmse(np.zeros_like(yw)), "header": str(path), "header_bytes": path.stat().st_size}


# -- exo3 -----------------------------------------------------------------------------------------------
def _gains(raw) -> X.PDGains:
    """Kp = 32·e^r, Kd = 4.5·e^r per joint: positive, and the study's gains at r = 0."""
    return X.PDGains(kp=32.0 * jnp.exp(raw["kp"]), kd=4.5 * jnp.exp(raw["kd"]))


def tune_exo3(job: TuneJob, progress=None) -> dict:
    robot = load("exo3")
    proto = S.Protocol()
    users = {"height_cm": jnp.asarray([u[0] for u in job.users], jnp.float32),
             "mass_kg": jnp.asarray([u[1] for u in job.users], jnp.float32)}

    def objective(raw, cond):
        q, q_ref = S.rollout(robot, _gains(raw), cond, proto)
        return S.objective(q, q_ref, robot.dt, proto)

    cfg = TuneConfig(steps=job.steps, lr=job.lr, chunk=max(1, min(10, job.steps)))
    t0 = time.perf_counter()
    res = tune(objective, {"kp": jnp.zeros(3), "kd": jnp.zeros(3)}, users, cfg,
               progress=_progress(progress, "Kp, Kd", cfg))
    t_tune = time.perf_counter() - t0

    @jax.jit
    def responses(gains):
        return jax.vmap(lambda c: S.rollout(robot, gains, c, proto))(users)

    rows, curves = [], {}
    for name, gains in (("study (Kp = 32, Kd = 4.5)", robot.default_gains()), ("tuned", _gains(res.params))):
        q, q_ref = jax.device_get(responses(gains))
        curves[name] = {"q": q, "q_ref": q_ref}
        m = jax.vmap(lambda a, b: S.metrics(a, b, robot.dt, proto))(q, q_ref)
        for i, (h, w) in enumerate(job.users):
            for j, joint in enumerate(X.JOINTS):
                rows.append({"gains": name, "height_cm": h, "mass_kg": w, "joint": joint,
                             "kp": float(gains.kp[j]), "kd": float(gains.kd[j]),
                             "overshoot_pct": float(m["overshoot_pct"][i, j]),
                             "settling_s": float(m["settling_s"][i, j]), "meets": bool(m["meets"][i, j])})
    return {"robot": "exo3", "job": dataclasses.asdict(job), "rows": rows,
            "tuning": {"gains": _history(res, t_tune)}, "curves": curves, "dt": robot.dt,
            "protocol": dataclasses.asdict(proto)}


# -- shared -----------------------------------------------------------------------------------------------
def _progress(factory, name: str, cfg: TuneConfig) -> Callable | None:
    if factory is None:
        return None
    bar = factory(f"tune {name}", cfg.steps, "step")

    def update(done, loss):
        bar.update(done, f"loss {float(jnp.mean(loss)):.4f}")
        if done >= cfg.steps:
            bar.close()

    return update


def _history(r: TuneResult, wall_s: float) -> dict:
    loss = np.asarray(r.history["loss"])
    return {"steps": int(loss.shape[-1]), "loss": loss.tolist(),
            "accepted": np.asarray(r.history["accepted"]).tolist(), "initial_loss": np.asarray(r.initial_loss).tolist(),
            "rejected_steps": np.asarray(r.rejected_steps).tolist(), "wall_s": wall_s}


def format_summary(r: dict) -> str:
    """Markdown: the results table and, for elbow1, the tuned controller's gain over the hand-tuned one."""
    if r["robot"] == "elbow1":
        lines = ["| controller | payload kg | RMS interaction torque N·m | M kg·m² | D N·m·s/rad | ff gain |",
                 "|---|---|---|---|---|---|"]
        for x in r["rows"]:
            div = " (diverged)" if x["diverged"] else ""
            prm = (f"{x['M']:.4f} | {x['D']:.4f} | {x['ff_gain']:.2f}" if x["controller"] != "control disabled"
                   else "— | — | —")
            lines.append(f"| {x['controller']} | {x['payload_kg']:.2f} | {x['rms_interaction_nm']:.3f}{div} | {prm} |")
        by = {(x["controller"], x["payload_kg"]): x["rms_interaction_nm"] for x in r["rows"]}
        hand = "hand-tuned (M = 0.1 + 0.09·m_p, D = 0.01)"
        lines.append("")
        for name in ("tuned per payload", "tuned M(m_p), D(m_p)", "hand-tuned + LSTM predictor",
                     "tuned per payload + LSTM predictor", "tuned M(m_p), D(m_p), FMG-classified payload"):
            for m in r["job"]["payloads_kg"]:
                gain = 100.0 * (1.0 - by[(name, m)] / by[(hand, m)])
                word = "lower" if gain >= 0 else "higher"
                lines.append(f"- {name}, {m:.2f} kg: RMS interaction torque {abs(gain):.1f}% {word} than hand-tuned")
        pr = r["predictor"]
        lines.append(f"- LSTM torque predictor ({pr['hidden']} units, 10 ms ahead) on held-out payloads and speed: "
                     f"RMSE {pr['lstm_rmse_nm']:.3f} N·m vs {pr['hold_rmse_nm']:.3f} N·m holding the last value")
        ps = r["payload_sensing"]
        lines.append(f"- FMG payload classifier ({len(ps['classes_kg'])} classes 0–{ps['classes_kg'][-1]} kg, "
                     f"5-fold over donnings): per-sample accuracy {100 * ps['accuracy']:.1f}%, "
                     f"majority vote per movement "
                     f"{100 * ps['vote_accuracy']:.1f}%; new donning: {r['job']['payloads_kg']} kg classified as "
                     f"{ps['estimated_kg']} kg")
        q = r["int8"]
        lines.append(f"- int8 (post-training, full-integer; C header {q['header_bytes']:,} bytes): payload classifier "
                     f"{100 * q['classifier_accuracy_float']:.1f}% → {100 * q['classifier_accuracy_int8']:.1f}% on "
                     f"held-out donnings; torque predictor RMSE {q['predictor_rmse_nm_float']:.3f} → "
                     f"{q['predictor_rmse_nm_int8']:.3f} N·m (holding the last value: "
                     f"{q['predictor_rmse_nm_hold']:.3f})")
        f = r["function_of_payload"]
        lines.append(f"- M(m_p) = softplus({f['M0']:.3f} + {f['M1']:.3f}·m_p), "
                     f"D(m_p) = softplus({f['D0']:.3f} + {f['D1']:.3f}·m_p), ff gain {f['ff']:.3f}")
    else:
        lines = ["| gains | joint | Kp psi/rad | Kd psi·s/rad | overshoot % (mean, max) | settling s (mean, max) | "
                 "users meeting ≤ 5 %, ≤ 0.3 s |", "|---|---|---|---|---|---|---|"]
        for name in dict.fromkeys(x["gains"] for x in r["rows"]):
            for joint in X.JOINTS:
                xs = [x for x in r["rows"] if x["gains"] == name and x["joint"] == joint]
                os_, st = [x["overshoot_pct"] for x in xs], [x["settling_s"] for x in xs]
                lines.append(f"| {name} | {joint} | {xs[0]['kp']:.1f} | {xs[0]['kd']:.2f} | "
                             f"{np.mean(os_):.1f}, {np.max(os_):.1f} | {np.mean(st):.3f}, {np.max(st):.3f} | "
                             f"{sum(x['meets'] for x in xs)}/{len(xs)} |")
    for name, h in r["tuning"].items():
        lines.append(f"- tuning {name}: {h['steps']} steps in {h['wall_s']:.0f} s (compile included), "
                     f"rejected (diverged) steps {h['rejected_steps']}")
    return "\n".join(lines)


def run(job: TuneJob, out: pathlib.Path, progress: Progress | None = None, *,
        log: Callable[[str], None] = print) -> dict:
    """Tune, evaluate, write results.json, summary.md and plots to `out`; returns the results."""
    from exolab import tune_plots

    out.mkdir(parents=True, exist_ok=True)
    if job.robot == "elbow1":
        r = tune_elbow(job, progress, header=out / "elbow_int8.h")
    else:
        r = tune_exo3(job, progress)
    summary = format_summary(r)
    log(summary)
    plots = tune_plots.plot_results(r, out)
    atomic_write(out / "summary.md", (f"# exolab tune --robot {job.robot}\n\n" + summary + "\n").encode())
    keep = {k: v for k, v in r.items() if k not in ("traces", "curves", "predictor_curve")}
    atomic_write(out / "results.json", (json.dumps(jsonable(keep), indent=2) + "\n").encode())
    log(f"wrote {out / 'results.json'}, {out / 'summary.md'}, {', '.join(str(p) for p in plots)}")
    return r

"""The study's online personalisation, simulated end to end through the bridge (`exolab bridge --sim`).

1. Meta-train the decoder on 6 simulated users' unloaded movements (`exolab personalize`'s protocol and
   code; orbax checkpoints under out/checkpoints, so a rerun reuses them).
2. One of the 2 unseen users wears the simulated exoskeleton (`exolab.online_rig.RigProcess`: MJX exo3, their
   muscles, their raw EMG and IMUs on a Trigno-shaped stream, the two boards on pty pairs). The host runs
   `bridge.loop.ControlLoop` at `rate_hz`: every 30 EMG samples the window's features
   (`tasks.myo_online.window_features`) go through the decoder, whose predicted joint angle (52 ms ahead)
   is the PD + gravity law's reference, at the offline generator's assistance level.
3. Before adaptation (meta-parameters): task 1 — follow a displayed reach (all three joints) with the hand
   inside a `band_cm` band around its path — `reps_task1` times; the first repetition's decoder windows and
   the angles the encoders then read become the support set. Task 2 — lift `load_kg` onto a surface at
   shoulder height — `reps_task2` times.
4. During a rest, the inner loop's 2 gradient steps run on the support set in a thread beside the loop, and
   the new parameters are swapped into the running decoder (the log's `decoder` field counts swaps).
5. After adaptation: both tasks again. Per repetition: RMS EMG (effort, mV), RMS human and exoskeleton
   torque (N·m), trajectory MSE against the displayed movement (deg²), the decoder's error (deg), and task
   failures: task 1 fails when the hand is outside the band for more than `max_outside` of the repetition;
   task 2 when the hand is below the surface at any time of the hold.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import pathlib
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from bridge import boards, log, safety, trigno
from bridge.loop import ControlLoop, LoopConfig
from exolab.online_rig import RigProcess, RigSpec
from learners.export import atomic_write
from mjx_models import exo3
from tasks import myo, myo_online
from tasks import signals as S

TASK_GOALS_DEG = {"track": (50.0, 20.0, 70.0), "lift": (75.0, 0.0, 70.0)}  # lift: the hand ≥ 10 cm above the
# shoulder at the goal for every simulated user (less for the sitting ones, whose trunk leans back 10°)
ORACLE_LEAD_S = 0.052  # how far ahead the decoder predicts (its last output step)
METRICS = (("rms_emg_mv", "RMS EMG (mV)"), ("rms_human_torque_nm", "RMS human torque (N·m)"),
           ("rms_exo_torque_nm", "RMS exoskeleton torque (N·m)"), ("trajectory_mse_deg2", "trajectory MSE (deg²)"),
           ("decoder_rmse_deg", "decoder error (deg RMSE)"))


@dataclasses.dataclass(frozen=True)
class OnlineJob:
    small_data: bool = False  # meta-train on the quick simulated dataset (tests)
    meta_epochs: int = 100
    reps_task1: int = 3
    reps_task2: int = 5
    move_s: float = 1.2  # each reach and each return
    rest_s: float = 0.8
    hold_s: float = 0.8
    settle_s: float = 1.5  # before the first repetition: the streams fill the decoder's buffers
    adapt_rest_s: float = 3.0  # the rest between the phases, while the adaptation runs beside the loop
    support_windows: int = 32  # decoder windows of the support repetition used to adapt (offline: 32 per shot)
    rate_hz: float = 250.0
    assist: float = 0.5  # share of the PD + gravity law the exoskeleton gives (the offline generator's)
    load_kg: float = 2.0
    band_cm: float = 2.0
    max_outside: float = 0.1
    oracle: bool = False  # reference = the displayed movement 52 ms ahead instead of the decoder (upper bound)
    seed: int = 0
    out: str = "runs/bridge_personalize"


@dataclasses.dataclass(frozen=True)
class Rep:
    phase: str  # "before" | "after"
    task: str  # "track" | "lift"
    index: int
    t0: float  # plant time, s
    t1: float


def timeline(job: OnlineJob) -> tuple[list[Rep], float, float]:
    """(repetitions, start of the adaptation rest, end of the session) in plant time."""
    rep_s = 2 * job.rest_s + 2 * job.move_s + job.hold_s
    reps, t, adapt_at = [], job.settle_s, 0.0
    for phase in ("before", "after"):
        if phase == "after":
            adapt_at, t = t, t + job.adapt_rest_s
        for task, n in (("track", job.reps_task1), ("lift", job.reps_task2)):
            for i in range(n):
                reps.append(Rep(phase, task, i, t, t + rep_s))
                t += rep_s
    return reps, adapt_at, t + job.rest_s


@dataclasses.dataclass(frozen=True)
class Plan:
    """plan(t (n,)) -> (q (n, 3) rad, q̇ (n, 3) rad/s): the displayed movement at plant times t — in each
    repetition a minimum-jerk reach from the start pose to its task's goal, a hold, and the return."""

    reps: tuple
    start_deg: tuple
    move_s: float
    rest_s: float
    hold_s: float

    def __call__(self, t):
        t = np.asarray(t, float)
        t0 = np.array([r.t0 for r in self.reps])
        start = np.deg2rad(np.asarray(self.start_deg, float))
        goals = np.deg2rad(np.array([TASK_GOALS_DEG[r.task] for r in self.reps]))
        i = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(self.reps) - 1)
        u = t - t0[i] - self.rest_s
        a = np.clip(u / self.move_s, 0, 1)
        b = np.clip((u - self.move_s - self.hold_s) / self.move_s, 0, 1)
        mj = lambda x: 10 * x**3 - 15 * x**4 + 6 * x**5  # noqa: E731
        dmj = lambda x: (30 * x**2 - 60 * x**3 + 30 * x**4) / self.move_s  # noqa: E731
        inside = (u >= 0)[:, None]
        d = goals[i] - start
        return start + d * np.where(inside, (mj(a) - mj(b))[:, None], 0.0), d * np.where(
            inside, (dmj(a) - dmj(b))[:, None], 0.0)


class SwappableDecoder:
    """The decoder as the loop calls it — fused window (W, 21) → reference (3,) deg (the last predicted
    step) — with parameters that `swap` replaces between calls; `version` counts swaps. While `record` is a
    list, every window is appended to it with its time (monotonic)."""

    def __init__(self, dec, params, norm, window: int):
        (ms, ss), (mt, st) = norm
        self._apply = jax.jit(lambda p, x: dec.apply(p, (x - ms) / ss) * st + mt)
        self.params, self.version, self.record = params, 0, None
        self(np.zeros((window, len(ms)), np.float32))  # compile

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.record is not None:
            self.record.append((time.monotonic(), x))
        return np.rad2deg(np.asarray(self._apply(self.params, x))[-1])

    def swap(self, params) -> None:
        self.params = params
        self.version += 1


def meta_model(job: OnlineJob, out: pathlib.Path, progress=None) -> dict:
    """Meta-train (or restore) the decoder on the 6 training users: dec, params, norm, maml, ds, split."""
    from exolab import personalize
    from learners.checkpoint import Checkpointer
    from learners.maml import decoder_predict, make_maml
    from learners.meta_train import train
    from learners.networks.decoders import make_decoder
    from tasks.taskset import stats

    base = personalize.PersonalizeConfig()
    mc = dataclasses.replace(base.maml, epochs=job.meta_epochs, eval_every=min(base.maml.eval_every, job.meta_epochs))
    myo_cfg = myo.small_config() if job.small_data else myo.default_config()
    key = jax.random.PRNGKey(job.seed)
    ds = myo.make_dataset(myo_cfg, key)
    split = myo.scenario_split(ds, "new_users_new_movements", seed=0)
    ts = ds.tasks
    st = stats(ts, split["train_tasks"], split["train_shots"])
    dec = make_decoder(personalize.DECODER_ALIASES["attention"], ts.horizon // ts.target_stride, 3)
    params0 = personalize.seeded(dec.init(jax.random.fold_in(key, 1), np.zeros((ts.window, 21), np.float32)), 1)
    maml = make_maml(mc, decoder_predict(dec))
    ckpt = Checkpointer(out / "checkpoints" / "maml", every=mc.eval_every)
    description = {"decoder": dec.describe(), "maml": dataclasses.asdict(mc), "small_data": job.small_data,
                   "seed": job.seed, "learner": "maml"}
    state, _ = train(maml, params0, ts, personalize.seeded(split, 1), personalize.seeded(st, 1),
                     jax.random.split(jax.random.fold_in(key, 2), 1), epochs=mc.epochs, eval_every=mc.eval_every,
                     checkpointer=ckpt, description=description, progress=progress)
    ckpt.close()
    params = jax.tree.map(lambda a: a[0], state.params)
    return {"dec": dec, "params": params, "norm": st, "maml": maml, "ds": ds, "split": split, "myo_cfg": myo_cfg,
            "window": ts.window, "horizon": ts.horizon, "target_stride": ts.target_stride}


def support_set(windows: list, ticks: list, m: int, horizon: int, stride: int):
    """(x (m, W, 21), y (m, T, 3) rad): m recorded windows spread evenly over the support repetition, each
    with the joint angles the encoders read over the next `horizon` EMG samples (every `stride`-th), as the
    offline task set pairs them."""
    t_tick = np.array([r["t"] for r in ticks])
    q_tick = np.deg2rad(np.array([r["q"] for r in ticks]))
    offsets = np.arange(0, horizon, stride) / S.EMG_HZ
    usable = [(t, x) for t, x in windows if t + offsets[-1] <= t_tick[-1]]
    if len(usable) < m:
        raise ValueError(f"the support repetition gave {len(usable)} decoder windows, fewer than "
                         f"support_windows={m}: lengthen the repetition or lower support_windows")
    pick = np.linspace(0, len(usable) - 1, m).round().astype(int)
    x = np.stack([usable[i][1] for i in pick])
    y = np.stack([np.stack([np.interp(usable[i][0] + offsets, t_tick, q_tick[:, j]) for j in range(3)], -1)
                  for i in pick])
    return x.astype(np.float32), y.astype(np.float32)


def run(job: OnlineJob = OnlineJob(), progress=None, log_fn=print) -> dict:
    out = pathlib.Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    mm = meta_model(job, out, progress)
    log_fn(f"meta-model: {job.meta_epochs} epochs on 6 users ({time.perf_counter() - t_start:.0f} s incl. data)")
    ds, split = mm["ds"], mm["split"]
    user_id = int(np.unique(ds.user[split["test_tasks"]])[0])
    user = ds.users[user_id]
    traits = myo.user_traits(user, mm["myo_cfg"])
    robot = exo3.Exo3()
    reps, adapt_at, end = timeline(job)
    plan = Plan(tuple(reps), tuple(robot.config.init_qpos_deg), job.move_s, job.rest_s, job.hold_s)
    lifts = tuple((r.t0, r.t1) for r in reps if r.task == "lift")
    rig = RigProcess(RigSpec(user, traits, mm["myo_cfg"], plan, lifts, job.load_kg, job.assist, end, job.seed))

    # the controller: the study's PD + gravity law from the user's unloaded arm model, at the assistance level
    ctrl_model = myo_online.user_model(robot, user, traits, 0.0)
    data0 = robot.make_data(ctrl_model)
    k = jnp.asarray(robot.config.torque_per_psi)
    grav = jax.jit(lambda q: job.assist * robot.gravity_torque(ctrl_model, data0, q) / k)
    gravity_fn = lambda q_deg: np.asarray(grav(jnp.deg2rad(jnp.asarray(q_deg, jnp.float32))))  # noqa: E731
    gravity_fn(np.zeros(3))
    decoder = SwappableDecoder(mm["dec"], mm["params"], mm["norm"], mm["window"])
    (ms, ss), (mt, st) = mm["norm"]
    adapt = jax.jit(lambda p, x, y: mm["maml"].adapt(p, (x - ms) / ss, (y - mt) / st)[0])
    T = mm["horizon"] // mm["target_stride"]
    jax.block_until_ready(adapt(mm["params"], np.zeros((job.support_windows, mm["window"], 21), np.float32),
                                np.zeros((job.support_windows, T, 3), np.float32)))  # compile before the clock
    features = lambda e, a, q: myo_online.window_features(e, a, q, mm["window"])  # noqa: E731

    ports = rig.ports
    act, enc = boards.BoardLink(ports["actuator"]), boards.BoardLink(ports["encoders"])
    emg = trigno.StreamClient("127.0.0.1", ports["emg"], trigno.EMG_CHANNELS)
    aux = trigno.StreamClient("127.0.0.1", ports["aux"], 9)
    if (out / "loop.jsonl").exists():  # one generation of the previous session's log is kept
        (out / "loop.jsonl").replace(out / "loop.prev.jsonl")
    lg = log.LoopLog(out / "loop.jsonl")
    cfg = LoopConfig(rate_hz=job.rate_hz, kp=job.assist * robot.config.kp, kd=job.assist * robot.config.kd,
                     emg_channels=tuple(range(len(myo.MUSCLES))), window=mm["window"],
                     emg_buffer=int(S.EMG_HZ), velocity_window_s=0.004,
                     limits=safety.Limits(max_velocity_dps=360.0))
    loop = ControlLoop(act, enc, lg, cfg, emg=emg, decoder=None if job.oracle else decoder, gravity_fn=gravity_fn,
                       reference_deg=np.asarray(robot.config.init_qpos_deg, float), aux=aux, features=features)
    support, ticks, adapt_info = reps[0], [], {}

    def adapt_beside(x, y):
        t0 = time.perf_counter()
        new = jax.block_until_ready(adapt(decoder.params, x, y))
        decoder.swap(new)
        adapt_info.update(seconds=time.perf_counter() - t0, swapped_at=rig.now())

    period = 1.0 / job.rate_hz
    rig.start()
    log_fn(f"session: {len(reps)} repetitions, {end:.0f} s in real time")
    next_t = rig.t0
    try:
        while (tp := rig.now()) < end:
            if not job.oracle and tp >= support.t0 and decoder.record is None and not adapt_info:
                decoder.record = []
            if tp >= support.t1 and decoder.record is not None:
                windows, decoder.record = decoder.record, None
                x, y = support_set(windows, ticks, job.support_windows, mm["horizon"], mm["target_stride"])
                adapt_info["support_windows"] = len(x)
            if tp >= adapt_at and "support_windows" in adapt_info and "thread" not in adapt_info:
                adapt_info["thread"] = threading.Thread(target=adapt_beside, args=(x, y), daemon=True)
                adapt_info["thread"].start()
            if job.oracle:
                loop.q_ref = np.rad2deg(plan(np.array([tp + ORACLE_LEAD_S]))[0][0])
            if tp >= 0:
                ticks.append(loop.step())
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        record = rig.finish()
    finally:
        rig.kill()
        lg.close()
        for c in (act, enc, emg, aux):
            c.close()
    thread = adapt_info.pop("thread", None)
    if thread is not None:
        thread.join()
    summary = _evaluate(job, robot, ctrl_model, record, rig.t0, reps, ticks, plan, adapt_info, adapt_at)
    summary["user"] = {"index": user_id, **{k: user[k] for k in ("height_cm", "mass_kg", "posture")}}
    summary["meta_epochs"], summary["small_data"] = job.meta_epochs, job.small_data
    atomic_write(out / "summary.json", json.dumps(summary, indent=1).encode())
    atomic_write(out / "repetitions.csv", _csv(summary["repetitions"]).encode())
    atomic_write(out / "summary.md", (format_table(summary) + "\n").encode())
    _plot(out / "session.png", out / "figure6.png", record, rig.t0, ticks, plan, reps, summary)
    return summary


def _evaluate(job, robot, model, rec, t0, reps, ticks, plan, adapt_info, adapt_at) -> dict:
    h = {"t": rec.t, "q": rec.q, "applied": rec.applied, "exo_torque": rec.exo_torque}
    t_emg, emg = rec.emg_t, rec.emg
    t_tick = np.array([r["t"] for r in ticks]) - t0
    q_ref = np.array([r["q_ref"] for r in ticks])
    q_enc = np.array([r["q"] for r in ticks])
    safety_ticks = np.array([r["safety"] is not None for r in ticks])
    hand_site, shoulder = robot._site["hand_load"], robot._body["upper_arm"]

    @jax.jit
    def kin(q):  # (n, 3) rad -> hand and shoulder positions (n, 3) m
        d = jax.vmap(lambda qq: mjx.kinematics(model, mjx.make_data(model).replace(qpos=qq)))(q)
        return d.site_xpos[:, hand_site], d.xpos[:, shoulder]

    up = -np.asarray(model.opt.gravity) / np.linalg.norm(np.asarray(model.opt.gravity))
    rows = []
    for r in reps:
        m = (h["t"] >= r.t0) & (h["t"] < r.t1)
        me = (t_emg >= r.t0) & (t_emg < r.t1)
        mt = (t_tick >= r.t0) & (t_tick < r.t1)
        q_plan = plan(h["t"][m])[0]
        sub = np.flatnonzero(m)[::5]  # 100 Hz for the hand
        hand, sh = (np.asarray(a) for a in kin(jnp.asarray(h["q"][sub], jnp.float32)))
        row = {
            "phase": r.phase, "task": r.task, "rep": r.index,
            "rms_emg_mv": float(np.sqrt(np.mean(emg[me] ** 2))),
            "rms_human_torque_nm": float(np.sqrt(np.mean(h["applied"][m] ** 2))),
            "rms_exo_torque_nm": float(np.sqrt(np.mean(h["exo_torque"][m] ** 2))),
            "trajectory_mse_deg2": float(np.mean(np.rad2deg(h["q"][m] - q_plan) ** 2)),
            "decoder_rmse_deg": float(np.sqrt(np.mean((q_ref[mt] - q_enc[mt]) ** 2))),
            "safety_ticks": int(safety_ticks[mt].sum()),
        }
        if r.task == "track":
            path, _ = (np.asarray(a) for a in kin(jnp.asarray(plan(np.linspace(r.t0, r.t1, 400))[0], jnp.float32)))
            dist = np.min(np.linalg.norm(hand[:, None] - path[None], axis=-1), axis=1)
            row["outside_band"] = float(np.mean(dist > job.band_cm / 100))
            row["max_deviation_cm"] = float(100 * dist.max())
            row["failed"] = bool(row["outside_band"] > job.max_outside)
        else:
            hold0 = r.t0 + job.rest_s + job.move_s
            th = h["t"][sub]
            held = (th >= hold0) & (th < hold0 + job.hold_s)
            height = (hand - sh) @ up
            row["min_height_in_hold_cm"] = float(100 * height[held].min())
            row["failed"] = bool(height[held].min() < 0.0)
        rows.append(row)
    swapped = adapt_info.get("swapped_at")
    return {
        "job": dataclasses.asdict(job), "repetitions": rows,
        "adaptation": {"support_windows": adapt_info.get("support_windows"), "seconds": adapt_info.get("seconds"),
                       "started_at_s": adapt_at, "swapped_at_s": swapped,
                       "swapped_before_after_phase": swapped is not None and swapped < adapt_at + job.adapt_rest_s},
        "ticks": len(ticks), "tick_period_ms": {"mean": float(1e3 * np.diff(t_tick).mean()),
                                                "sd": float(1e3 * np.diff(t_tick).std()),
                                                "max": float(1e3 * np.diff(t_tick).max())},
        "decoder_versions": sorted({r.get("decoder") for r in ticks}),
        "plant_steps_skipped": rec.skipped, "encoder_frames_overflowed": rec.overflows,
    }


def _mean_sd(v) -> str:
    v = np.asarray(v, float)
    return f"{v.mean():.3g} ± {v.std():.2g}" if len(v) > 1 else f"{v.mean():.3g}"


def format_table(summary: dict) -> str:
    """The study's Figure 6 as a table: each metric before vs after adaptation, per task (mean ± SD)."""
    rows = summary["repetitions"]
    cols = [(t, p) for t in ("track", "lift") for p in ("before", "after")]
    sel = {c: [r for r in rows if (r["task"], r["phase"]) == c] for c in cols}
    head = "| metric | " + " | ".join(f"{'task 1 (track)' if t == 'track' else 'task 2 (lift)'} {p}" for t, p in cols)
    lines = [head + " |", "|---" * (len(cols) + 1) + "|"]
    for key, name in METRICS:
        lines.append(f"| {name} | " + " | ".join(_mean_sd([r[key] for r in sel[c]]) for c in cols) + " |")
    lines.append("| failures | " + " | ".join(f"{sum(r['failed'] for r in sel[c])}/{len(sel[c])}" for c in cols) + " |")
    a = summary["adaptation"]
    a, tp = summary["adaptation"], summary["tick_period_ms"]
    if summary["job"]["oracle"]:
        lines += ["", "Oracle reference (the displayed movement 52 ms ahead, no decoder): the table's upper bound."]
    else:
        lines += ["", f"Adaptation: 2 inner steps on {a['support_windows']} windows of the first task-1 repetition, "
                  f"{1e3 * a['seconds']:.0f} ms beside the loop; swapped in at {a['swapped_at_s']:.2f} s without "
                  f"stopping it."]
    lines += [f"Loop {summary['ticks']} ticks, period {tp['mean']:.2f} ± {tp['sd']:.2f} ms (max {tp['max']:.1f}); "
              f"plant steps skipped {summary['plant_steps_skipped']}."]
    return "\n".join(lines)


def _csv(rows: list[dict]) -> str:
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
    f = io.StringIO()
    w = csv.DictWriter(f, keys)
    w.writeheader()
    w.writerows(rows)
    return f.getvalue()


def _plot(session_path, fig6_path, rec, t0, ticks, plan, reps, summary) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = {"t": rec.t, "q": rec.q}
    t_tick = np.array([r["t"] for r in ticks]) - t0
    q_ref = np.array([r["q_ref"] for r in ticks])
    fig, ax = plt.subplots(4, 1, figsize=(13, 9), sharex=True)
    for j in range(3):
        ax[j].plot(h["t"], np.rad2deg(plan(h["t"])[0][:, j]), "k--", lw=1, label="displayed movement")
        ax[j].plot(h["t"], np.rad2deg(h["q"][:, j]), lw=1.2, label="arm (encoders)")
        ax[j].plot(t_tick, q_ref[:, j], lw=0.8, alpha=0.8, label="decoder reference")
        ax[j].set_ylabel(f"{exo3.JOINTS[j]} (deg)")
    t_emg, emg = rec.emg_t, rec.emg
    ax[3].plot(t_emg[::4], np.abs(emg[::4]).mean(1), lw=0.5, color="0.3")
    ax[3].set(ylabel="|EMG| mean (mV)", xlabel="time (s)")
    for a in ax:
        for r in reps:
            a.axvspan(r.t0, r.t1, color="C2" if r.task == "lift" else "C0", alpha=0.06 if r.phase == "before" else 0.12)
        if summary["adaptation"]["swapped_at_s"] is not None:
            a.axvline(summary["adaptation"]["swapped_at_s"], color="r", lw=1)
    ax[0].legend(fontsize=7, loc="upper right")
    ax[0].set_title("online personalisation through the bridge (shading: blue task 1, green task 2 with the load; "
                    "red line: adapted parameters swapped in)", fontsize=9)
    fig.tight_layout()
    fig.savefig(session_path, dpi=90)
    plt.close(fig)

    rows = summary["repetitions"]
    fig, ax = plt.subplots(1, len(METRICS), figsize=(3.2 * len(METRICS), 3.2))
    for a, (key, name) in zip(ax, METRICS, strict=True):
        for i, task in enumerate(("track", "lift")):
            for k, phase in enumerate(("before", "after")):
                v = [r[key] for r in rows if r["task"] == task and r["phase"] == phase]
                if v:
                    a.bar(i + 0.38 * k - 0.19, np.mean(v), 0.36, yerr=np.std(v) if len(v) > 1 else None,
                          color=f"C{k}", label=phase if i == 0 else None, capsize=3)
        a.set_xticks([0, 1], ["task 1\ntrack", f"task 2\nlift {summary['job']['load_kg']:g} kg"])
        a.set_title(name, fontsize=9)
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(fig6_path, dpi=90)
    plt.close(fig)

"""The study's online personalisation, simulated end to end through the bridge (`exolab bridge --sim`).

1. Meta-train the decoder on 6 simulated users' unloaded movements (`exolab personalize`'s protocol and
   code; orbax checkpoints under out/checkpoints, so a rerun reuses them).
2. One of the 2 unseen users wears the simulated exoskeleton (`exolab.online_rig.RigProcess`: MJX exo3, their
   muscles, their raw EMG and IMUs on a Trigno-shaped stream, the two boards on pty pairs). The host runs
   `bridge.loop.ControlLoop` at `rate_hz`: every 30 EMG samples the window's features (the offline
   generator's causal pipeline, streaming: `tasks.myo_online.OnlineFeatures`) go through the decoder, whose
   predicted joint angle (52 ms ahead) is the PD + gravity law's reference, at the offline generator's assistance level.
3. Before adaptation (meta-parameters): task 1 — follow a displayed reach (all three joints) with the hand
   inside a `band_cm` band around its path — `reps_task1` times; the first repetition's decoder windows and
   the angles the encoders then read become the support set. Task 2 — lift `load_kg` onto a surface at
   shoulder height — `reps_task2` times.
4. During a rest, the inner loop's 2 gradient steps (or `adapt_steps` of `adapt_optimizer`) run on the
   support set in a thread beside the loop, and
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
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from bridge import boards, log, safety, trigno
from bridge.loop import DEVICE_FAULTS, ControlLoop, LoopConfig
from exolab.online_rig import RigProcess, RigSpec
from exolab.progress import Progress, meta_progress
from learners.export import atomic_write
from learners.maml import make_maml
from mjx_models import exo3
from tasks import myo, myo_cache, myo_online
from tasks import signals as S

TASK_GOALS_DEG = {"track": (50.0, 20.0, 70.0), "lift": (75.0, 0.0, 85.0)}  # lift: the hand 15–26 cm above
# the shoulder at the goal for the 8 simulated users (least for the sitting ones, whose trunk leans back 10°)
ORACLE_LEAD_S = 0.052  # how far ahead the oracle reference is (the study's horizon)
METRICS = (("rms_emg_mv", "RMS EMG (mV)"), ("rms_human_torque_nm", "RMS human torque (N·m)"),
           ("rms_exo_torque_nm", "RMS exoskeleton torque (N·m)"), ("trajectory_mse_deg2", "trajectory MSE (deg²)"),
           ("decoder_rmse_deg", "decoder reference − current angle (deg RMS)"),
           ("pred_decoder_deg", "prediction error: decoder (deg RMSE)"),
           ("pred_hold_deg", "prediction error: hold the last reading (deg RMSE)"),
           ("pred_velocity_deg", "prediction error: constant velocity (deg RMSE)"),
           ("pred_acceleration_deg", "prediction error: constant acceleration (deg RMSE)"))
PREDICTORS = ("decoder", "hold", "velocity", "acceleration")
FIT_TICKS = (3, 5, 8, 12)  # candidate fit lengths of the extrapolations, in loop ticks


SIM_AUX = {"aux_width": 9, "aux_gyro": tuple(range(9))}  # the simulated rig's AUX port: 9 gyroscope channels


@dataclasses.dataclass(frozen=True)
class OnlineJob:
    """`exolab bridge`: the study's online personalisation through the hardware bridge (its Figure 6)."""

    small_data: bool = False  # meta-train on the quick simulated dataset (tests)
    meta_epochs: int = 100  # meta-training epochs (as `exolab personalize`)
    reps_task1: int = 3  # task-1 repetitions per phase, the first of them the support set
    reps_task2: int = 5  # task-2 repetitions per phase (the study's)
    move_s: float = 1.2  # each reach and each return, s
    rest_s: float = 0.8  # rest between repetitions, s
    hold_s: float = 0.8  # hold at the target, s
    settle_s: float = 1.5  # before the first repetition: the streams fill the decoder's buffers
    adapt_rest_s: float = 3.0  # the rest between the phases, while the adaptation runs beside the loop
    support_windows: int = 32  # decoder windows of the support repetition used to adapt (offline: 32 per shot)
    adapt_steps: int = 2
    """gradient steps of the adaptation beside the loop (the study's inner loop: 2 SGD steps at 3e-4)"""
    adapt_optimizer: Literal["sgd", "adam"] = "sgd"  # the adaptation's optimiser
    adapt_lr: float = 3e-4  # the adaptation's learning rate (e.g. 10 Adam steps at 1e-3)
    rate_hz: float = 100.0  # control-loop rate, Hz
    max_unacked: int = 10  # actuator commands left unacknowledged (and periods) before the loop stops (AckLost)
    assist: float = 0.5  # share of the PD + gravity law the exoskeleton gives (the offline generator's)
    load_kg: float = 2.0  # load in the hand in task 2
    band_cm: float = 2.0  # task 1: the hand must stay within this band around the displayed reach
    max_outside: float = 0.1  # task 1: share of the time outside the band that still counts as success
    oracle: bool = False  # reference = the displayed movement 52 ms ahead instead of the decoder (upper bound)
    seed: int = 0  # PRNG seed

    def __post_init__(self):
        if self.adapt_optimizer not in ("sgd", "adam"):
            raise ValueError(f"adapt_optimizer must be 'sgd' or 'adam', got {self.adapt_optimizer!r}")
        for f in ("meta_epochs", "reps_task1", "adapt_steps", "support_windows", "max_unacked"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be ≥ 1 (task 1's first repetition is the support set), "
                                 f"got {getattr(self, f)}")
        for f in ("move_s", "rate_hz", "adapt_lr", "band_cm"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0, got {getattr(self, f)}")
        if self.reps_task2 < 0 or not 0 <= self.assist <= 1:
            raise ValueError(f"reps_task2 must be ≥ 0 and assist in [0, 1], got {self.reps_task2}, {self.assist}")


@dataclasses.dataclass(frozen=True)
class Devices:
    """Where the bridge's devices are: a simulated rig (`sim`) or a real one's ports."""

    sim: bool = False  # simulated devices (boards on ptys, Trigno on TCP)
    port: str | None = None  # real rig: the actuator board's serial port, e.g. /dev/ttyACM0
    encoders: str | None = None  # real rig: the encoder board's serial port, e.g. /dev/ttyACM1
    emg: str | None = None  # real rig: the Trigno EMG stream as HOST:PORT (its SDK's 50043)
    aux: str | None = None
    """real rig: the Trigno AUX (IMU) stream as HOST:PORT, 144 channels per frame (None: the EMG host, port 50044)"""
    aux_gyro: tuple[int, ...] = (3, 4, 5, 12, 13, 14, 21, 22, 23)
    """real rig: the 9 gyroscope channels among the AUX port's 144 (sensors 1–3 with the per-sensor order acc, gyro,
    mag xyz; check your SDK's layout)"""

    def ports(self) -> dict | None:
        """`run`'s `ports` for a real rig, None for the simulated one; a ValueError where neither is named."""
        real = [f for f in ("port", "encoders", "emg") if getattr(self, f)]
        if real and self.sim:
            raise ValueError("--sim runs simulated devices; leave out --port/--encoders/--emg, or drop --sim")
        if real and len(real) < 3:
            missing = sorted({"port", "encoders", "emg"} - set(real))
            raise ValueError(f"the real rig needs --port, --encoders and --emg; missing: --{', --'.join(missing)}")
        if not real and not self.sim:
            raise ValueError("say where the devices are: --sim (simulated rig), or --port/--encoders/--emg")
        if self.sim:
            return None
        emg = _host_port(self.emg)
        return {"actuator": self.port, "encoders": self.encoders, "emg": emg,
                "aux": _host_port(self.aux) if self.aux else (emg[0], 50044), "aux_width": trigno.AUX_CHANNELS,
                "aux_gyro": tuple(self.aux_gyro)}


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"{text!r} is not HOST:PORT (e.g. 192.168.1.10:50043)")
    return host, int(port)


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

    def __post_init__(self):  # the arrays every call needs (the rig calls it twice per plant chunk)
        object.__setattr__(self, "_t0", np.array([r.t0 for r in self.reps]))
        object.__setattr__(self, "_start", np.deg2rad(np.asarray(self.start_deg, float)))
        object.__setattr__(self, "_goals", np.deg2rad(np.array([TASK_GOALS_DEG[r.task] for r in self.reps])))

    def __call__(self, t):
        t = np.asarray(t, float)
        t0, start, goals = self._t0, self._start, self._goals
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
        record = self.record  # the session sets it to None while the loop's decoder thread calls this
        if record is not None:
            record.append((time.monotonic(), x))
        return np.rad2deg(np.asarray(self._apply(self.params, x))[-1])

    def swap(self, params) -> None:
        self.params = params
        self.version += 1


def meta_model(job: OnlineJob, out: pathlib.Path, progress: Progress | None = None) -> dict:
    """Meta-train (or restore) the decoder on the 6 training users: dec, params, norm, maml, ds, split."""
    from exolab import personalize
    from learners.checkpoint import Checkpointer
    from learners.maml import decoder_predict
    from learners.meta_train import train
    from learners.networks.decoders import make_decoder
    from tasks.taskset import stats

    base = personalize.PersonalizeConfig()
    mc = dataclasses.replace(base.maml, epochs=job.meta_epochs, eval_every=min(base.maml.eval_every, job.meta_epochs))
    # the simulated wearer's EMG is synthesised in real time from its muscle torque (`myo_online.EmgSynth`, the
    # torque source): meta-training sees the same population (the musculoskeletal one is too slow for a live rig)
    myo_cfg = dataclasses.replace(myo.small_config() if job.small_data else myo.default_config(), emg_source="torque")
    key = jax.random.PRNGKey(job.seed)
    ds = myo_cache.dataset(myo_cfg, key)
    split = myo.scenario_split(ds, "new_users_new_movements", seed=0)
    ts = ds.tasks
    st = stats(ts, split["train_tasks"], split["train_shots"])
    # the main job's decoder: a correction to the encoders' extrapolation, its fit tuned on the training users
    residual, prior = personalize.decoder_prior(base.prior, ts, split, st, list(myo.ENCODER_CHANNELS),
                                                jax.random.fold_in(key, 4))
    dec = make_decoder(personalize.DECODER_ALIASES["attention"], ts.horizon // ts.target_stride, 3,
                       residual=residual, prior=prior)
    params0 = personalize.seeded(dec.init(jax.random.fold_in(key, 1), np.zeros((ts.window, 21), np.float32)), 1)
    maml = make_maml(mc, decoder_predict(dec))
    params = params0
    if not job.oracle:  # the oracle's reference needs no decoder
        ckpt = Checkpointer(out / "checkpoints" / "maml", every=mc.eval_every)
        bar, on_epoch = meta_progress(progress, "meta-training", mc.epochs)
        description = {"decoder": dec.describe(), "maml": dataclasses.asdict(mc), "small_data": job.small_data,
                       "seed": job.seed, "learner": "maml"}
        state, _ = train(maml, params0, ts, personalize.seeded(split, 1), personalize.seeded(st, 1),
                         jax.random.split(jax.random.fold_in(key, 2), 1), epochs=mc.epochs,
                         eval_every=mc.eval_every, checkpointer=ckpt, description=description, progress=on_epoch)
        ckpt.close()
        if bar:
            bar.close()
        params = state.params
    params = jax.tree.map(lambda a: a[0], params)
    user_id = int(np.unique(ds.user[split["test_tasks"]])[0])  # the first of the 2 users never trained on
    return {"dec": dec, "params": params, "norm": st, "maml": maml, "myo_cfg": myo_cfg, "user_id": user_id,
            "user": ds.users[user_id], "traits": myo.user_traits(ds.users[user_id], myo_cfg),
            "window": ts.window, "horizon": ts.horizon, "target_stride": ts.target_stride}


def support_set(windows: list, ticks: list, m: int, horizon: int, stride: int):
    """(x (m, W, 21), y (m, T, 3) rad): m recorded windows spread evenly over the support repetition, each
    with the joint angles the encoders read stride, 2·stride, …, horizon EMG samples after it, as the offline
    task set pairs them (`tasks.signals.gather_windows`)."""
    t_tick = np.array([r["t"] for r in ticks])
    q_tick = np.deg2rad(np.array([r["q"] for r in ticks]))
    offsets = np.arange(1, horizon // stride + 1) * stride / S.EMG_HZ
    usable = [(t, x) for t, x in windows if t + offsets[-1] <= t_tick[-1]]
    if len(usable) < m:
        raise ValueError(f"the support repetition gave {len(usable)} decoder windows, fewer than "
                         f"support_windows={m}: lengthen the repetition or lower support_windows")
    pick = np.linspace(0, len(usable) - 1, m).round().astype(int)
    x = np.stack([usable[i][1] for i in pick])
    y = np.stack([np.stack([np.interp(usable[i][0] + offsets, t_tick, q_tick[:, j]) for j in range(3)], -1)
                  for i in pick])
    return x.astype(np.float32), y.astype(np.float32)


def run(job: OnlineJob, out: pathlib.Path, progress: Progress | None = None, *, log_fn=print,
        mm: dict | None = None, ports: dict | None = None, t0: float | None = None) -> dict:
    """The whole experiment; writes summary.json, summary.md, repetitions.csv, loop.jsonl and plots to `out`.

    mm: the meta-model (`meta_model`'s dict; default: trained or restored here). ports: the devices'
    {"actuator", "encoders": serial ports, "emg": (host, port), "aux": (host, port), "aux_width": channels per
    AUX frame, "aux_gyro": the 9 gyroscope channels among them} of a real rig; default: a simulated rig is
    spawned (9 AUX channels, all gyroscopes). t0: the session's start (monotonic) when the devices keep their own clock.
    """
    if ports is not None:
        ports = {**SIM_AUX, **ports}
        if len(ports["aux_gyro"]) != 9 or not all(0 <= c < ports["aux_width"] for c in ports["aux_gyro"]):
            raise ValueError(f"aux_gyro must name the 9 gyroscope channels among the {ports['aux_width']} AUX "
                             f"channels, got {ports['aux_gyro']}")
        _preflight(ports)  # a missing device fails now, not after minutes of meta-training
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if mm is None:
        t_start = time.perf_counter()
        mm = meta_model(job, out, progress)
        log_fn(f"meta-model: {0 if job.oracle else job.meta_epochs} epochs on 6 users "
               f"({time.perf_counter() - t_start:.0f} s incl. data)")
    user, traits = mm["user"], mm["traits"]
    robot = exo3.Exo3()
    reps, adapt_at, end = timeline(job)
    plan = Plan(tuple(reps), tuple(robot.config.init_qpos_deg), job.move_s, job.rest_s, job.hold_s)
    rig = None
    if ports is None:
        lifts = tuple((r.t0, r.t1) for r in reps if r.task == "lift")
        rig = RigProcess(RigSpec(user, traits, mm["myo_cfg"], plan, lifts, job.load_kg, job.assist, end, job.seed))

    links = []
    try:
        ctrl_model, gravity_fn, decoder, adapt = _host_side(job, robot, mm)
        if rig is not None:
            p = rig.ports
            ports = {"actuator": p["actuator"], "encoders": p["encoders"], "emg": ("127.0.0.1", p["emg"]),
                     "aux": ("127.0.0.1", p["aux"]), **SIM_AUX}
        act, enc = boards.BoardLink(ports["actuator"]), boards.BoardLink(ports["encoders"])
        links += [act, enc]
        emg = trigno.StreamClient(*ports["emg"], trigno.EMG_CHANNELS)
        links.append(emg)
        aux = trigno.StreamClient(*ports["aux"], ports["aux_width"])
        links.append(aux)
        log.rotate(out / "loop.jsonl")  # one generation of the previous session's log and samples is kept
        lg = log.LoopLog(out / "loop.jsonl")
        links.append(lg)
        cfg = LoopConfig(rate_hz=job.rate_hz, max_unacked=job.max_unacked,
                         kp=job.assist * robot.config.kp, kd=job.assist * robot.config.kd,
                         emg_channels=tuple(range(len(myo.MUSCLES))), window=mm["window"],
                         velocity_window_s=0.004,
                         limits=safety.Limits(max_velocity_dps=360.0))
        gyro = list(ports["aux_gyro"])
        features = myo_online.OnlineFeatures(mm["myo_cfg"], mm["window"], gyro_columns=gyro)
        loop = ControlLoop(act, enc, lg, cfg, emg=emg, decoder=None if job.oracle else decoder,
                           gravity_fn=gravity_fn, reference_deg=np.asarray(robot.config.init_qpos_deg, float),
                           aux=aux, features=features)
        t0 = rig.start() if rig is not None else (time.monotonic() if t0 is None else t0)
        log_fn(f"session: {len(reps)} repetitions, {end:.0f} s in real time")
        ticks, adapt_info, stopped = _session(job, loop, decoder, adapt, plan, reps, adapt_at, end, t0, mm,
                                              cues=log_fn if rig is None else None)
        record = rig.finish() if rig is not None else None
    finally:
        if rig is not None:
            rig.kill()
        for c in links:
            c.close()
    lead_s = ORACLE_LEAD_S if job.oracle else mm["horizon"] / S.EMG_HZ  # the decoder's last output step
    summary = _evaluate(job, robot, ctrl_model, record, t0, reps, ticks, plan, adapt_info, adapt_at, lead_s)
    summary["stopped"] = stopped
    summary["user"] = {"index": mm["user_id"], **{k: user[k] for k in ("height_cm", "mass_kg", "posture")}}
    summary["meta_epochs"], summary["small_data"] = job.meta_epochs, job.small_data
    atomic_write(out / "summary.json", json.dumps(summary, indent=1).encode())
    atomic_write(out / "repetitions.csv", _csv(summary["repetitions"]).encode())
    atomic_write(out / "summary.md", (format_table(summary) + "\n").encode())
    _plot(out / "session.png", out / "figure6.png", t0, ticks, plan, reps, summary)
    return summary


def _host_side(job: OnlineJob, robot, mm: dict):
    """What the host computes, compiled before the clock starts: the controller's model of the (unloaded)
    arm, its gravity compensation at the assistance level (psi), the swappable decoder, the adaptation
    (params, x, y) -> params."""
    ctrl_model = myo_online.user_model(robot, mm["user"], mm["traits"], 0.0)
    data0 = robot.make_data(ctrl_model)
    k = jnp.asarray(robot.config.torque_per_psi)
    grav = jax.jit(lambda q: job.assist * robot.gravity_torque(ctrl_model, data0, q) / k)
    gravity_fn = lambda q_deg: np.asarray(grav(jnp.deg2rad(jnp.asarray(q_deg, jnp.float32))))  # noqa: E731
    gravity_fn(np.zeros(3))
    decoder = SwappableDecoder(mm["dec"], mm["params"], mm["norm"], mm["window"])
    (ms, ss), (mt, st) = mm["norm"]
    inner = make_maml(dataclasses.replace(mm["maml"].config, inner_optimizer=job.adapt_optimizer,
                                          inner_lr=job.adapt_lr, inner_steps=job.adapt_steps), mm["maml"].predict)
    adapt = jax.jit(lambda p, x, y: inner.adapt(p, (x - ms) / ss, (y - mt) / st)[0])
    T = mm["horizon"] // mm["target_stride"]
    jax.block_until_ready(adapt(mm["params"], np.zeros((job.support_windows, mm["window"], 21), np.float32),
                                np.zeros((job.support_windows, T, 3), np.float32)))
    return ctrl_model, gravity_fn, decoder, adapt


def _preflight(ports: dict) -> None:
    """Open and close every device link once (raises LinkLost / StreamLost with what to check)."""
    for port in (ports["actuator"], ports["encoders"]):
        boards.BoardLink(port).close()
    for key, channels in (("emg", trigno.EMG_CHANNELS), ("aux", ports["aux_width"])):
        trigno.StreamClient(*ports[key], channels).close()


def _session(job, loop, decoder, adapt, plan, reps, adapt_at, end, t0, mm, cues=None):
    """Tick the loop from t0 to `end`: record the support repetition, adapt beside the loop during the rest,
    swap. Returns (tick records, adaptation info, "done" or why the loop stopped). `cues(text)` announces
    each repetition (for a person on a real rig)."""
    support, ticks, info = reps[0], [], {}

    def adapt_beside(x, y):
        t = time.perf_counter()
        new = jax.block_until_ready(adapt(decoder.params, x, y))
        decoder.swap(new)
        info.update(seconds=time.perf_counter() - t, swapped_at=time.monotonic() - t0)

    period, next_t, announced, thread = 1.0 / job.rate_hz, t0, set(), None
    try:
        while (tp := time.monotonic() - t0) < end:
            cur = next((r for r in reps if r.t0 <= tp < r.t1), None)
            if cues is not None and cur is not None and cur not in announced:
                announced.add(cur)
                cues(f"{tp:6.1f} s  {cur.phase} adaptation: task {1 if cur.task == 'track' else 2} ({cur.task}) "
                     f"repetition {cur.index + 1}: start moving in {job.rest_s:.1f} s")
            if not job.oracle and tp >= support.t0 and decoder.record is None and "support_windows" not in info:
                decoder.record = []
            if tp >= support.t1 and decoder.record is not None:
                windows, decoder.record = decoder.record, None
                x, y = support_set(windows, ticks, job.support_windows, mm["horizon"], mm["target_stride"])
                info["support_windows"] = len(x)
            if tp >= adapt_at and "support_windows" in info and thread is None:
                thread = threading.Thread(target=adapt_beside, args=(x, y), daemon=True)
                thread.start()
            if job.oracle:
                loop.q_ref = np.rad2deg(plan(np.array([tp + ORACLE_LEAD_S]))[0][0])
            if tp >= 0:
                ticks.append(loop.step())
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        stopped = "done"
    except BaseException as e:  # any fault, Ctrl-C included: zero pressure first (the loop's safe stop)
        stopped = loop.stop_on(e)
        if not isinstance(e, DEVICE_FAULTS):
            raise
    if thread is not None:
        thread.join()
    return ticks, info, stopped


def prediction_errors(t: np.ndarray, q: np.ndarray, q_ref: np.ndarray, lead_s: float, rate_hz: float,
                      tune: np.ndarray) -> tuple[dict, dict]:
    """Squared error (n, 3) deg² of every predictor of the angle `lead_s` ahead at each tick, NaN where that
    future is not in the record: the decoder's reference q_ref (n, 3) and the trivial predictors from the
    encoder readings q (n, 3) deg at tick times t (n,) s — hold the last reading, and constant-velocity and
    constant-acceleration extrapolation (`learners.kinematic_baselines.weights`, ticks taken as 1/rate_hz
    apart) through the last `fit` ticks, the fit of FIT_TICKS with the least error on the ticks `tune` (n,)
    bool. Returns (errors per predictor, the chosen fits)."""
    from learners import kinematic_baselines as KB

    truth = np.stack([np.interp(t + lead_s, t, q[:, j], right=np.nan) for j in range(3)], 1)
    step = lead_s * rate_hz

    def extrapolate(kind, fit):
        w = KB.weights(kind, [step], fit)[0]
        out = np.full_like(q, np.nan)
        if len(q) >= fit:
            win = np.lib.stride_tricks.sliding_window_view(q, fit, axis=0)  # (n - fit + 1, 3, fit)
            out[fit - 1:] = win @ w
        return out

    errs, fits = {"decoder": (q_ref - truth) ** 2, "hold": (q - truth) ** 2}, {}
    for kind in ("velocity", "acceleration"):
        cands = {f: (extrapolate(kind, f) - truth) ** 2 for f in FIT_TICKS}
        fits[kind] = min(cands, key=lambda f: np.nanmean(cands[f][tune]) if np.isfinite(cands[f][tune]).any()
                         else np.inf)
        errs[kind] = cands[fits[kind]]
    return errs, fits


def _evaluate(job, robot, model, rec, t0, reps, ticks, plan, adapt_info, adapt_at, lead_s) -> dict:
    """Per-repetition metrics from what the host saw (encoders, commands, the EMG stream); the wearer's own
    torque from the simulated rig's record (`rec`; None on a real rig: NaN). Every predictor of the angle
    `lead_s` ahead (the decoder's last output step) is scored on the same ticks (`prediction_errors`; the
    extrapolations' fits chosen on the before phase)."""
    t_tick = np.array([r["t"] for r in ticks]) - t0
    q_enc = np.array([r["q"] for r in ticks])
    q_ref = np.array([r["q_ref"] for r in ticks])
    before = np.zeros(len(ticks), bool)
    for r in reps:
        if r.phase == "before":
            before |= (t_tick >= r.t0) & (t_tick < r.t1)
    errs, fits = prediction_errors(t_tick, q_enc, q_ref, lead_s, job.rate_hz, before & np.isfinite(q_enc).all(1))
    exo_torque = np.array([r["cmd"] for r in ticks]) * np.asarray(robot.config.torque_per_psi)
    emg_n = np.array([r.get("emg_n", 0) for r in ticks])
    emg_ms = np.array([r.get("emg_ms", 0.0) for r in ticks])
    safety_ticks = np.array([r["safety"] is not None for r in ticks])
    hand_site, shoulder = robot._site["hand_load"], robot._body["upper_arm"]

    @jax.jit
    def kin(q):  # (n, 3) rad -> hand and shoulder positions (n, 3) m
        d = jax.vmap(lambda qq: mjx.kinematics(model, mjx.make_data(model).replace(qpos=qq)))(q)
        return d.site_xpos[:, hand_site], d.xpos[:, shoulder]

    up = -np.asarray(model.opt.gravity) / np.linalg.norm(np.asarray(model.opt.gravity))
    hand_all, sh_all = (np.asarray(a) for a in kin(jnp.asarray(np.deg2rad(np.nan_to_num(q_enc)), jnp.float32)))
    rows = []
    for r in reps:
        m = (t_tick >= r.t0) & (t_tick < r.t1) & np.isfinite(q_enc).all(axis=1)
        if not m.any() or t_tick[m].max() < r.t1 - 2.0 / job.rate_hz:  # the loop stopped before or during it
            rows.append({"phase": r.phase, "task": r.task, "rep": r.index, "ran": False})
            continue
        q_plan = np.rad2deg(plan(t_tick[m])[0])
        hand, sh = hand_all[m], sh_all[m]
        human = np.nan
        if rec is not None:
            mh = (rec.t >= r.t0) & (rec.t < r.t1)
            human = float(np.sqrt(np.mean(rec.applied[mh] ** 2)))
        row = {
            "phase": r.phase, "task": r.task, "rep": r.index, "ran": True,
            "rms_emg_mv": float(np.sqrt(np.sum(emg_n[m] * emg_ms[m]) / max(1, np.sum(emg_n[m])))),
            "rms_human_torque_nm": human,
            "rms_exo_torque_nm": float(np.sqrt(np.mean(exo_torque[m] ** 2))),
            "trajectory_mse_deg2": float(np.mean((q_enc[m] - q_plan) ** 2)),
            "decoder_rmse_deg": float(np.sqrt(np.mean((q_ref[m] - q_enc[m]) ** 2))),
            **{f"pred_{k}_deg": float(np.sqrt(np.nanmean(e[m]))) if np.isfinite(e[m]).any() else float("nan")
               for k, e in errs.items()},
            "safety_ticks": int(safety_ticks[m].sum()),
        }
        if r.task == "track":
            path, _ = (np.asarray(a) for a in kin(jnp.asarray(plan(np.linspace(r.t0, r.t1, 400))[0], jnp.float32)))
            dist = np.min(np.linalg.norm(hand[:, None] - path[None], axis=-1), axis=1)
            row["outside_band"] = float(np.mean(dist > job.band_cm / 100))
            row["max_deviation_cm"] = float(100 * dist.max())
            row["failed"] = bool(row["outside_band"] > job.max_outside)
        else:
            hold0 = r.t0 + job.rest_s + job.move_s
            th = t_tick[m]
            held = (th >= hold0) & (th < hold0 + job.hold_s)
            height = (hand - sh) @ up
            row["min_height_in_hold_cm"] = float(100 * height[held].min())
            row["failed"] = bool(height[held].min() < 0.0)
        rows.append(row)
    swapped = adapt_info.get("swapped_at")
    dt = np.diff(t_tick)
    during = (t_tick[1:] >= adapt_at) & (t_tick[1:] <= (swapped if swapped is not None else adapt_at))
    late = np.array([r["safety"] == "decoder late" for r in ticks[1:]])
    return {
        "job": dataclasses.asdict(job), "repetitions": rows,
        "adaptation": {"support_windows": adapt_info.get("support_windows"), "seconds": adapt_info.get("seconds"),
                       "started_at_s": adapt_at, "swapped_at_s": swapped,
                       "swapped_before_after_phase": swapped is not None and swapped < adapt_at + job.adapt_rest_s,
                       "loop_max_tick_ms": float(1e3 * dt[during].max()) if during.any() else None,
                       "loop_decoder_late_ticks": int(late[during].sum())},
        "prediction": {"lead_s": lead_s, "fit_ticks": fits},
        "ticks": len(ticks), "tick_period_ms": {"mean": float(1e3 * dt.mean()), "sd": float(1e3 * dt.std()),
                                                "max": float(1e3 * dt.max())},
        "decoder_versions": sorted({r.get("decoder") for r in ticks} - {None}),
        "plant_steps_skipped": None if rec is None else rec.skipped,
        "encoder_frames_overflowed": None if rec is None else rec.overflows,
    }


def _mean_sd(v) -> str:
    v = np.asarray(v, float)
    if not len(v):
        return "–"
    return f"{v.mean():.3g} ± {v.std():.2g}" if len(v) > 1 else f"{v.mean():.3g}"


def format_table(summary: dict) -> str:
    """The study's Figure 6 as a table: each metric before vs after adaptation per task (mean ± SD over the
    repetitions) and Welch's t-test p between them."""
    from scipy import stats

    rows = [r for r in summary["repetitions"] if r["ran"]]  # those the loop finished
    sel = {(t, p): [r for r in rows if (r["task"], r["phase"]) == (t, p)] for t in ("track", "lift")
           for p in ("before", "after")}
    lines = []
    if summary["stopped"] != "done":
        lines += [f"**The loop {summary['stopped']}**: {len(rows)} of {len(summary['repetitions'])} repetitions "
                  f"ran to their end; the table holds those.", ""]
    head = "| metric | task 1 (track) before | after | p | task 2 (lift) before | after | p |"
    lines += [head, "|---|---|---|---|---|---|---|"]
    for key, name in METRICS:
        cells = []
        for task in ("track", "lift"):
            b, a = ([r[key] for r in sel[(task, p)]] for p in ("before", "after"))
            p = stats.ttest_ind(b, a, equal_var=False).pvalue if min(len(b), len(a)) > 1 else float("nan")
            cells += [_mean_sd(b), _mean_sd(a), "–" if not np.isfinite(p) else f"{p:.2g}"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    fails = [f"{sum(r['failed'] for r in sel[(t, p)])}/{len(sel[(t, p)])}" for t in ("track", "lift")
             for p in ("before", "after")]
    lines.append(f"| failures | {fails[0]} | {fails[1]} | | {fails[2]} | {fails[3]} | |")
    a, tp = summary["adaptation"], summary["tick_period_ms"]
    if summary["job"]["oracle"]:
        lines += ["", "Oracle reference (the displayed movement 52 ms ahead, no decoder): the table's upper bound."]
    else:
        j = summary["job"]
        how = f"{j['adapt_steps']} {j['adapt_optimizer']} steps at {j['adapt_lr']:g}"
        if a["swapped_at_s"] is None:
            lines += ["", f"Adaptation ({how}): not swapped in before the loop stopped."]
        else:
            lines += ["", f"Adaptation: {how} on {a['support_windows']} windows of the first task-1 repetition, "
                      f"{1e3 * a['seconds']:.0f} ms beside the loop; swapped in at {a['swapped_at_s']:.2f} s without "
                      f"stopping it ({'before' if a['swapped_before_after_phase'] else 'after'} the after-phase "
                      f"began; meanwhile the longest tick took {a['loop_max_tick_ms']:.0f} ms and "
                      f"{a['loop_decoder_late_ticks']} ticks had a late decoder)."]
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


def _plot(session_path, fig6_path, t0, ticks, plan, reps, summary) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_tick = np.array([r["t"] for r in ticks]) - t0
    q_ref = np.array([r["q_ref"] for r in ticks])
    q_enc = np.array([r["q"] for r in ticks])
    fig, ax = plt.subplots(4, 1, figsize=(13, 9), sharex=True)
    for j in range(3):
        ax[j].plot(t_tick, np.rad2deg(plan(t_tick)[0][:, j]), "k--", lw=1, label="displayed movement")
        ax[j].plot(t_tick, q_enc[:, j], lw=1.2, label="arm (encoders)")
        ax[j].plot(t_tick, q_ref[:, j], lw=0.8, alpha=0.8, label="decoder reference")
        ax[j].set_ylabel(f"{exo3.JOINTS[j]} (deg)")
    got = np.array([r.get("emg_n", 0) > 0 for r in ticks])
    ax[3].plot(t_tick[got], np.sqrt([r["emg_ms"] for r, g in zip(ticks, got, strict=True) if g]), lw=0.5,
               color="0.3")
    ax[3].set(ylabel="EMG RMS per tick (mV)", xlabel="time (s)")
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

    rows = [r for r in summary["repetitions"] if r["ran"]]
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

"""Hardware-in-the-loop with no hardware: the bridge's control loop drives the MJX `exo3` through simulated
boards on pty pairs, and the same PD + gravity law runs purely in simulation as the baseline.

The simulated rig: a plant thread steps `exo3` (passive arm inside, 1 kg optional hand load) once per 2 ms
of wall time with the actuator board's latest pressure; the encoder board streams the joint angles at 500 Hz
as quadrature counts. The host side is exactly `bridge.loop.ControlLoop` (framing, safety, watchdog, fsync'ed
log) following a minimum-jerk reach-and-return reference, with gravity compensation from the controller's
model of the arm. The baseline is `exo3.pd_control` on the same reference inside one jitted `lax.scan`, so the
difference is what the bridge costs: latency, 500 Hz → loop-rate sampling, framing and scheduling jitter.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from bridge import boards, log, safety
from bridge.loop import ControlLoop, LoopConfig
from learners.export import atomic_write
from mjx_models import exo3
from mjx_models import load as load_robot


@dataclasses.dataclass(frozen=True)
class SimRig:
    """`exolab bridge --experiment tracking`: the PD + gravity law through the bridge against pure simulation."""

    seconds: float = 4.0  # length of the reach and return, s
    rate_hz: float = 250.0  # control-loop rate, Hz
    load_kg: float = 0.0  # load in the hand
    start_deg: tuple[float, ...] = (0.0, 0.0, 10.0)  # start posture (shoulder flexion, abduction, elbow), deg
    reach_deg: tuple[float, ...] = (40.0, 20.0, 70.0)  # the reach's target posture, deg
    max_velocity_dps: float = 180.0  # the safety layer's velocity limit
    velocity_window_s: float = 0.004  # the loop's encoder-velocity window
    delay_margin_ms: tuple[float, ...] = (5.0, 10.0, 20.0)  # extra actuation delays tried in pure simulation


def reference(t: np.ndarray, rig: SimRig) -> np.ndarray:
    """(T, 3) deg: minimum-jerk reach from start to reach in the first half, back in the second."""
    half = rig.seconds / 2
    s = np.clip(np.where(t < half, t / half, 2.0 - t / half), 0.0, 1.0)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    a, b = np.asarray(rig.start_deg), np.asarray(rig.reach_deg)
    return a + (b - a) * s[..., None]


def _robot(rig: SimRig, delay_s: float | None = None):
    """exo3 for the rig; `delay_s` replaces the default actuation dead time (0.02 s)."""
    over = {"load_kg": rig.load_kg, "init_qpos_deg": rig.start_deg}
    return load_robot("exo3", config_overrides=over if delay_s is None else {**over, "delay_s": delay_s})


def simulated_baseline(rig: SimRig, extra_delay_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The PD + gravity law at 500 Hz in pure simulation, with `extra_delay_s` added to the actuation's dead
    time: (t (T,), q (T, 3) deg)."""
    robot = _robot(rig, exo3.default_config().delay_s + extra_delay_s) if extra_delay_s else _robot(rig)
    dt = robot.config.ctrl_dt
    t = np.arange(0.0, rig.seconds, dt)
    ref = jnp.deg2rad(jnp.asarray(reference(t, rig), jnp.float32))
    model = robot.mjx_model

    def step(state, q_ref):
        u = robot.pd_control(model, state, q_ref)
        state = robot.step(state, u)
        return state, state.data.qpos

    _, q = jax.jit(lambda s: jax.lax.scan(step, s, ref))(robot.reset(jax.random.PRNGKey(0)))
    return t, np.rad2deg(np.asarray(q))


class _Plant:
    """Steps exo3 in real time: each call advances by the 2 ms steps due since the start (up to `CHUNK`, in
    one jitted scan with the others masked), so a slow host call does not slow the physics' clock."""

    CHUNK = 8

    def __init__(self, robot, board: boards.SimulatedBoard):
        self.robot, self.board = robot, board

        def multi(state, pressure, n):
            def body(s, i):
                nxt = robot.step(s, pressure)
                return jax.tree.map(lambda a, b: jnp.where(i < n, a, b), nxt, s), None

            return jax.lax.scan(body, state, jnp.arange(self.CHUNK))[0]

        self._multi = jax.jit(multi)
        # jitted: an eager reset runs MJX op by op (slower than compiling it) and its state's arrays would make
        # the step compile a second time once it is fed its own outputs
        self.state = jax.jit(robot.reset)(jax.random.PRNGKey(0))
        self.state = self._multi(self.state, jnp.zeros(3, jnp.float32), 0)  # compile before the clock starts
        self.q_deg = np.rad2deg(np.asarray(self.state.data.qpos))
        self.alive, self.steps, self.behind = True, 0, 0
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._t0 = time.monotonic()
        self._thread.start()

    def _run(self):
        dt = self.robot.config.ctrl_dt
        while self.alive:
            due = int((time.monotonic() - self._t0) / dt) - self.steps
            if due <= 0:
                time.sleep(0.0005)
                continue
            n = min(due, self.CHUNK)
            self.behind += due - n  # steps skipped when the host fell more than a chunk behind
            self.state = self._multi(self.state, jnp.asarray(self.board.pressure, jnp.float32), n)
            self.q_deg = np.rad2deg(np.asarray(self.state.data.qpos))
            self.steps += due


def run(rig: SimRig, out: pathlib.Path, progress=None) -> dict:
    """The tracking comparison into `out` (summary.json, plots); `progress` is unused (one short loop)."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = _robot(rig)
    data0 = jax.jit(robot.reset)(jax.random.PRNGKey(0)).data
    k = jnp.asarray(robot.config.torque_per_psi)
    grav = jax.jit(lambda q: robot.gravity_torque(robot.mjx_model, data0, q) / k)
    gravity_fn = lambda q_deg: np.asarray(grav(jnp.deg2rad(jnp.asarray(q_deg, jnp.float32))))  # noqa: E731
    gravity_fn(np.zeros(3))
    act = boards.SimulatedBoard("actuator")
    plant = _Plant(robot, act)
    enc = boards.SimulatedBoard("encoder", lambda: plant.q_deg, rate_hz=500.0)
    a, e = boards.BoardLink(act.port), boards.BoardLink(enc.port)
    lg = log.LoopLog(out / "loop.jsonl")
    cfg = LoopConfig(rate_hz=rig.rate_hz, velocity_window_s=rig.velocity_window_s,
                     limits=safety.Limits(max_velocity_dps=rig.max_velocity_dps))
    loop = ControlLoop(a, e, lg, cfg, gravity_fn=gravity_fn, reference_deg=np.asarray(rig.start_deg, float))
    plant.start()
    t0 = time.monotonic()
    period = 1.0 / rig.rate_hz
    next_t = t0
    ts, qs, refs = [], [], []
    try:
        while (now := time.monotonic()) - t0 < rig.seconds:
            loop.q_ref = reference(np.array(now - t0), rig)
            rec = loop.step()
            ts.append(now - t0)
            qs.append(plant.q_deg.copy())
            refs.append(rec["q_ref"])
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
    except BaseException as e:  # a fault between ticks (Ctrl-C in the sleep) stops as one in a tick does
        loop.stop_on(e)
        raise
    finally:
        plant.alive = False
        lg.close()
        a.close()
        e.close()
        act.unplug()
        enc.unplug()
    ts, qs, refs = np.array(ts), np.array(qs), np.array(refs)
    tb, qb = simulated_baseline(rig)
    rmse = lambda q, r: np.sqrt(np.mean((q - r) ** 2, axis=0))  # noqa: E731
    margin = {f"{1e3 * d:g}": rmse(simulated_baseline(rig, d)[1], reference(tb, rig)).tolist()
              for d in np.asarray(rig.delay_margin_ms) / 1e3}
    summary = {
        "rig": dataclasses.asdict(rig), "ticks": int(len(ts)), "plant_steps": int(plant.steps),
        "plant_steps_skipped": int(plant.behind),
        "hil_rmse_deg": rmse(qs, refs).tolist(), "sim_rmse_deg": rmse(qb, reference(tb, rig)).tolist(),
        "sim_rmse_deg_with_extra_delay_ms": margin,
        "tick_period_ms": {"mean": float(1e3 * np.diff(ts).mean()), "sd": float(1e3 * np.diff(ts).std())},
        "acks": int(a.decoder.stats.frames), "encoder_frames": int(e.decoder.stats.frames),
        "encoder_frames_lost": int(e.decoder.stats.seq_gaps),
    }
    atomic_write(out / "summary.json", json.dumps(summary, indent=1).encode())
    _plot(out / "tracking.png", ts, qs, tb, qb, rig)
    return summary


def _plot(path, ts, qs, tb, qb, rig: SimRig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.5), sharex=True)
    for j in range(3):
        ax[j].plot(tb, reference(tb, rig)[:, j], "k--", lw=1, label="reference")
        ax[j].plot(tb, qb[:, j], lw=1.2, label="simulation (500 Hz, no bridge)")
        ax[j].plot(ts, qs[:, j], lw=1.2, label=f"through the bridge ({rig.rate_hz:g} Hz loop, pty links)")
        ax[j].set(title=exo3.JOINTS[j], xlabel="time (s)", ylabel="deg")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

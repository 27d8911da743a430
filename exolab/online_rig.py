"""A simulated wearer in the simulated exoskeleton, behind the study's device protocols, in a device process.

`RigProcess(spec)` spawns a process (the "hardware") that runs, until `spec.end_s`:
- the plant: a thread stepping the user's MJX `exo3` once per 2 ms of wall time with the exoskeleton's line
  pressure (from the actuator board) plus the wearer's muscle torque (`myo_online.human_torque` on the
  intended movement `spec.plan`); the wearer holds `spec.load_kg` during the repetitions of the "lift" task;
- the actuator board and the encoder board (500 Hz) on pty pairs (`bridge.boards.SimulatedBoard`); the encoder
  board sends every computed plant step's angles once, in order (`StepSamples`), as a real board samples the
  joint every 2 ms, also when the plant computes its steps in bursts;
- a Trigno-shaped base station (`bridge.trigno.SimulatedBase`) serving the wearer's raw EMG (16 sensors,
  the first 9 on the study's muscles) and, on a second port, the three IMUs' gyroscopes (9 channels, deg/s).
The host process sees only the pty paths and TCP ports (`.ports`), as it would see real devices; its clock
and the rig's are both CLOCK_MONOTONIC, so `.now()` is the rig's plant time. `finish()` waits for the end
and returns what the plant did at 500 Hz (`Record`: the wearer's torque, which no real rig measures); the rig's
devices stay open until then, so a host tick that straddles `end_s` still reaches its boards.
"""

from __future__ import annotations

import collections
import dataclasses
import multiprocessing as mp
import threading
import time
from collections.abc import Callable

import numpy as np

START_DELAY_S = 0.5  # the host connects between the rig's ready signal and its clock's start


@dataclasses.dataclass(frozen=True)
class RigSpec:
    user: dict
    traits: dict
    myo_cfg: object  # tasks.myo.MyoConfig
    plan: Callable  # plan(t (n,)) -> (q, q̇) (n, 3) rad, rad/s; picklable
    lift_windows: tuple  # ((t0, t1), ...) plant-time spans during which the wearer holds load_kg
    load_kg: float
    assist: float
    end_s: float
    seed: int = 0


@dataclasses.dataclass
class Record:
    t: np.ndarray  # (T,) plant time of each simulated 2 ms step
    applied: np.ndarray  # (T, 3) the wearer's joint torque, N·m (what no real rig measures)
    q: np.ndarray  # (T, 3) joint angles, rad
    skipped: int  # 2 ms steps the plant skipped because it fell more than a chunk behind
    overflows: int  # encoder frames lost while the host was not reading


class StepSamples:
    """What a board sampling at the plant's rate reads from a plant that computes its steps in bursts: each
    computed step's row once, in order (`put` rows (n, k), then one call per sample); the last row again while no
    new step has been computed. At most `maxlen` rows wait: a board that falls behind loses the oldest."""

    def __init__(self, first: np.ndarray, maxlen: int):
        self.last = np.asarray(first)
        self._pending: collections.deque[np.ndarray] = collections.deque(maxlen=maxlen)

    def put(self, rows: np.ndarray) -> None:
        self._pending.extend(np.asarray(rows))  # deque appends and pops are atomic: no lock with the board thread

    def __call__(self) -> np.ndarray:
        try:
            self.last = self._pending.popleft()
        except IndexError:
            pass
        return self.last


class _Plant:
    CHUNK = 8  # plant steps per jitted call at most (a late call catches up in one go)

    def __init__(self, spec: RigSpec):
        import jax
        import jax.numpy as jnp

        from bridge import boards, trigno
        from mjx_models import exo3
        from tasks import myo_online
        from tasks import signals as S

        robot = exo3.Exo3()
        self.spec, self.robot, self.dt = spec, robot, robot.config.ctrl_dt
        self.models = {kg: myo_online.user_model(robot, spec.user, spec.traits, kg) for kg in (0.0, spec.load_kg)}
        self.emd = float(spec.traits["emd"])

        def chunk(model, state, plan_now, plan_ahead, pressure, n):
            def body(s, inp):
                i, (pq, pqd), (eq, eqd) = inp
                applied = myo_online.human_torque(robot, model, s.data, pq, pqd, 0.0, spec.assist)
                ahead = myo_online.human_torque(robot, model, s.data, eq, eqd, self.emd, spec.assist)
                s2 = robot.step_with(model, s.replace(data=s.data.replace(qfrc_applied=applied)), pressure)
                s2 = jax.tree.map(lambda a, b: jnp.where(i < n, a, b), s2, s)
                return s2, (applied, ahead, s2.data.qpos, s2.obs[6:15])

            return jax.lax.scan(body, state, (jnp.arange(self.CHUNK), plan_now, plan_ahead))

        self._chunk = jax.jit(chunk)
        self._f32 = lambda a: jnp.asarray(a, jnp.float32)
        # jitted: an eager reset runs MJX op by op (slower than compiling it) and its state's arrays would make
        # the chunk compile a second time once it is fed its own outputs
        self.state = jax.jit(robot.reset_with)(self.models[0.0], jax.random.PRNGKey(spec.seed))
        z = (np.zeros((self.CHUNK, 3), np.float32),) * 2
        self.state, _ = self._chunk(self.models[0.0], self.state, z, z, np.zeros(3, np.float32), 0)  # compile
        self.encoder_samples = StepSamples(np.rad2deg(np.asarray(self.state.data.qpos)), maxlen=2 * self.CHUNK)
        self.hist = {k: [] for k in ("t", "applied", "ahead", "q", "gyro")}
        self.lock = threading.Lock()
        self.steps = self.skipped = 0
        self.t0 = time.monotonic() + 1e9  # until `run`: plant time is far negative (no steps, zero drive)
        self.emg_synth = myo_online.EmgSynth(spec.traits, spec.myo_cfg, seed=spec.user["seed"] + 17)
        self.S, self.trigno = S, trigno
        self.actuator = boards.SimulatedBoard("actuator")
        self.encoders = boards.SimulatedBoard("encoder", self.encoder_samples, rate_hz=S.ENCODER_HZ)
        self.emg_base = trigno.SimulatedBase(self._emg_source, trigno.EMG_CHANNELS, S.EMG_HZ)
        self.aux_base = trigno.SimulatedBase(self._gyro_source, 9, S.IMU_HZ)

    def now(self) -> float:
        return time.monotonic() - self.t0

    def run(self, t0: float) -> None:
        self.t0 = t0
        while time.monotonic() < t0:
            time.sleep(0.001)
        self.encoders.overflows = 0  # frames the host missed while it was still setting up do not count
        lifts = np.asarray(self.spec.lift_windows, float).reshape(-1, 2)
        while (now := self.now()) < self.spec.end_s:
            due = int(now / self.dt) - self.steps
            if due <= 0:
                time.sleep(0.0005)
                continue
            n = min(due, self.CHUNK)
            t = (self.steps + due - n + 1 + np.arange(self.CHUNK)) * self.dt  # the newest n of the due steps
            lifting = bool(np.any((lifts[:, 0] <= t[0]) & (t[0] < lifts[:, 1])))
            model = self.models[self.spec.load_kg if lifting else 0.0]
            plan_now = tuple(self._f32(a) for a in self.spec.plan(t))
            plan_ahead = tuple(self._f32(a) for a in self.spec.plan(t + self.emd))
            p = self._f32(self.actuator.pressure)
            self.state, out = self._chunk(model, self.state, plan_now, plan_ahead, p, n)
            out = [t[:n]] + [np.asarray(a[:n]) for a in out]
            with self.lock:
                for key, a in zip(self.hist, out, strict=True):
                    self.hist[key].append(a)
            self.encoder_samples.put(np.rad2deg(out[3]))
            self.skipped += due - n
            self.steps += due

    def _recent(self, key: str, t: np.ndarray, width: int) -> np.ndarray:
        """`key` of the history at plant times t (the newest step at or before each; zeros before the start)."""
        with self.lock:
            tt, xx = self.hist["t"][-64:], self.hist[key][-64:]
        if not tt:
            return np.zeros((len(t), width))
        tt, xx = np.concatenate(tt), np.concatenate(xx)
        return xx[np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)]

    def _emg_source(self, n: int) -> np.ndarray:
        t = self.now() - (n - 1 - np.arange(n)) / self.S.EMG_HZ
        emg = self.emg_synth(self._recent("ahead", t, 3))
        out = np.zeros((n, self.trigno.EMG_CHANNELS), np.float32)
        out[:, : emg.shape[1]] = emg
        return out

    def _gyro_source(self, n: int) -> np.ndarray:
        t = self.now() - (n - 1 - np.arange(n)) / self.S.IMU_HZ
        return self._recent("gyro", t, 9).astype(np.float32)

    def record(self) -> Record:
        with self.lock:
            h = {k: np.concatenate(v) for k, v in self.hist.items()}
        return Record(h["t"], h["applied"], h["q"], int(self.skipped), int(self.encoders.overflows))

    def close(self) -> None:
        self.emg_base.close()
        self.aux_base.close()
        self.actuator.unplug()
        self.encoders.unplug()


def _main(conn, spec: RigSpec) -> None:
    try:
        plant = _Plant(spec)
        conn.send({"actuator": plant.actuator.port, "encoders": plant.encoders.port,
                   "emg": plant.emg_base.port, "aux": plant.aux_base.port})
        t0 = conn.recv()
        plant.run(t0)
        conn.send(plant.record())
        conn.poll(60.0)  # the devices stay plugged in until the host is done with them (`finish`): a host
        plant.close()  # tick that began just before end_s must not find its board gone
    except Exception as e:  # the host must hear why the rig died, not wait forever
        conn.send(RuntimeError(f"the simulated rig failed: {type(e).__name__}: {e}"))
        raise


class RigProcess:
    """The rig in its own (spawned) process: `.ports`, `.start()`, `.now()`, `.finish() -> Record`."""

    def __init__(self, spec: RigSpec, ready_timeout_s: float = 300.0):
        ctx = mp.get_context("spawn")  # JAX's threads do not survive fork
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_main, args=(child, spec), daemon=True)
        self._proc.start()  # it builds and compiles while the host does the same
        self._ports, self._timeout, self.end_s = None, ready_timeout_s, spec.end_s

    @property
    def ports(self) -> dict:
        """The devices' pty paths and TCP ports (waits until the rig is ready)."""
        if self._ports is None:
            self._ports = self._receive(self._timeout)
        return self._ports

    def _receive(self, timeout_s: float):
        if not self._conn.poll(timeout_s):
            self._proc.kill()
            raise TimeoutError(f"the simulated rig did not answer within {timeout_s:.0f} s")
        msg = self._conn.recv()
        if isinstance(msg, Exception):
            raise msg
        return msg

    def start(self, at: float | None = None) -> float:
        """Start the rig's clock at monotonic time `at` (default: `START_DELAY_S` from now); returns it."""
        self.t0 = time.monotonic() + START_DELAY_S if at is None else at
        self._conn.send(self.t0)
        return self.t0

    def now(self) -> float:
        return time.monotonic() - self.t0

    def finish(self) -> Record:
        rec = self._receive(max(60.0, self.end_s - self.now() + 60.0))
        self._conn.send("unplug")
        self._proc.join(10)
        return rec

    def kill(self) -> None:
        if self._proc.is_alive():
            self._proc.kill()

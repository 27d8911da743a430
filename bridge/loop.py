"""The exoskeleton's control loop on the host: sensors → decoder → PD + gravity compensation → safety → boards.

Each tick (`step`, at `rate_hz`):
1. take in the actuator board's acknowledgements: more than `max_unacked` commands unacknowledged, the oldest
   for more than `max_unacked` control periods, raises `boards.AckLost`; a log the disk refused raises `log.LogFailed`;
2. read every encoder frame (angles, board-clock velocity) and every EMG frame waiting (ring buffer of the
   decoder's window, e.g. 250 ms); kick the watchdog of each link that delivered;
3. every `hop` new EMG samples (30 in the study), hand the window to the decoder, which runs in a thread beside
   the tick, and wait for it at most `decoder_deadline_s`: a result not there by then is dropped and the tick
   (and every tick until a result is on time) commands zero, "decoder late". The window is the last `window`
   EMG samples, or with `features` whatever `features(emg (emg_buffer, C), aux (aux_buffer, A), encoders
   (encoder_buffer, 3) deg)` makes of the buffered streams (newest sample last; run and timed with the decoder),
   or, when `features` is a streaming extractor (a `push` method), the newest window that
   `features.push(emg (n, C), aux (m, A), encoders (k, 3) deg)` returns for each tick's new samples, pushed in
   every tick that received any, EMG or not (its filters carry their state from tick to tick, as the offline
   pipeline's do; it returns None until full);
4. pressure = Kp (q_ref − q) − Kd q̇ + gravity_fn(q) (the study's Kp = 32, Kd = 4.5, psi per rad and per rad/s);
5. zero pressure while any link is silent past its timeout (default: the encoders `ENCODER_TIMEOUT_PERIODS`
   control periods, EMG and IMU `STREAM_TIMEOUT_PERIODS`) or the decoder is late; `safety.clamp` always;
6. queue the tick's record (angles, velocity, reference, command, safety reason, the number of EMG samples that
   arrived and their mean square) and every raw sample that arrived in it for the log (`bridge.log.LoopLog`,
   written by its own thread: the tick never waits on the disk), then send the command (never blocking).
The safety contract (docs/bridge.md): any exception in a tick or between ticks — a lost board (`LinkLost`,
`AckLost`) or EMG stream (`StreamLost`), a failed log, a decoder or gravity-model error, Ctrl-C — makes the
loop send zero pressure first and log the cause after (`safe_stop`). `run` then returns the reason for a lost
device and re-raises anything else.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
import time
from collections.abc import Callable

import numpy as np

from bridge import boards, safety
from bridge.log import LogFailed, LoopLog
from bridge.trigno import StreamClient, StreamLost

ENCODER_TIMEOUT_PERIODS = 0.75  # the encoders (500 Hz) deliver in every tick of a loop up to 250 Hz: a tick that
# finds no new frame ¾ of a period or more after the last one commands zero, so a stall is caught within two
# periods of the last frame
STREAM_TIMEOUT_PERIODS = 2.0  # EMG and IMU streams
DEVICE_FAULTS = (boards.LinkLost, StreamLost, LogFailed)  # `run` returns these as its reason; others re-raise


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 100.0
    kp: float = 32.0
    kd: float = 4.5
    hop: int = 30  # EMG samples between decoder calls
    window: int = 481  # EMG samples the decoder sees (250 ms at 1925.925 Hz)
    emg_channels: tuple = ()  # which stream channels feed the decoder (empty = all)
    emg_buffer: int = 0  # EMG samples kept for `features` (0 = window)
    aux_buffer: int = 150  # IMU (AUX) samples kept (~1 s at 148 Hz)
    encoder_buffer: int = 500  # encoder samples kept (1 s at 500 Hz)
    decoder_deadline_s: float = 0.010
    velocity_window_s: float = 0.010  # joint velocity = slope over the encoder samples of this window
    timeouts: tuple = ()  # (("encoders", s), ("emg", s), ("aux", s)) overrides; default in control periods above
    max_unacked: int = 10  # commands the actuator may leave unacknowledged before the loop stops (0.1 s at 100 Hz)
    limits: safety.Limits = safety.Limits()

    def __post_init__(self):
        for f in ("rate_hz", "decoder_deadline_s", "velocity_window_s"):
            if not 0 < getattr(self, f) < math.inf:
                raise ValueError(f"LoopConfig.{f} must be positive and finite, got {getattr(self, f)}")
        if not (0 <= self.kp < math.inf and 0 <= self.kd < math.inf):
            raise ValueError(f"LoopConfig.kp and kd must be finite and ≥ 0, got {self.kp}, {self.kd}")
        for f in ("hop", "window", "max_unacked"):
            if getattr(self, f) < 1:
                raise ValueError(f"LoopConfig.{f} must be ≥ 1, got {getattr(self, f)}")
        if min(self.emg_buffer, self.aux_buffer, self.encoder_buffer) < 0:
            raise ValueError("LoopConfig's buffers must be ≥ 0 samples")
        unknown = {k for k, _ in self.timeouts} - {"encoders", "emg", "aux"}
        if unknown:
            raise ValueError(f"LoopConfig.timeouts names unknown links {sorted(unknown)}: use encoders, emg, aux")
        safety.Watchdog(dict(self.timeouts), 0.0)  # refuses NaN, inf and non-positive timeouts
        if not isinstance(self.limits, safety.Limits):
            raise ValueError(f"LoopConfig.limits must be a safety.Limits, got {type(self.limits).__name__}")

    def timeout(self, link: str) -> float:
        """Seconds `link` may stay silent before the loop commands zero."""
        periods = ENCODER_TIMEOUT_PERIODS if link == "encoders" else STREAM_TIMEOUT_PERIODS
        return dict(self.timeouts).get(link, periods / self.rate_hz)


class _Beside:
    """Runs fn(*args) in a daemon thread, one call at a time: `submit`, then `poll(wait_s)`."""

    def __init__(self, fn: Callable):
        self.fn, self.busy = fn, False
        self._todo: queue.SimpleQueue = queue.SimpleQueue()
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        threading.Thread(target=self._run, daemon=True, name="decoder").start()

    def _run(self) -> None:
        while True:
            args = self._todo.get()
            try:
                self._done.put((self.fn(*args), None))
            except BaseException as e:  # handed to the tick, which stops the loop
                self._done.put((None, e))

    def submit(self, *args) -> None:
        self.busy = True
        self._todo.put(args)

    def poll(self, wait_s: float = 0.0):
        """(True, output) when the call has finished (re-raising its exception), else (False, None)."""
        try:
            out, err = self._done.get(timeout=wait_s) if wait_s > 0 else self._done.get_nowait()
        except queue.Empty:
            return False, None
        self.busy = False
        if err is not None:
            raise err
        return True, out


class ControlLoop:
    def __init__(self, actuator: boards.BoardLink, encoders: boards.BoardLink, log: LoopLog,
                 config: LoopConfig = LoopConfig(), emg: StreamClient | None = None,
                 decoder: Callable[[np.ndarray], np.ndarray] | None = None,
                 gravity_fn: Callable[[np.ndarray], np.ndarray] | None = None,
                 reference_deg: np.ndarray | None = None, aux: StreamClient | None = None,
                 features: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None):
        n_in = len(config.emg_channels) or (emg.channels if emg else 0)
        want = getattr(decoder, "input_shape", None)
        if decoder is not None and emg is None:
            raise ValueError("a decoder needs an EMG stream (emg=StreamClient(...))")
        if decoder is not None and config.decoder_deadline_s > 1.0 / config.rate_hz:
            raise ValueError(f"decoder_deadline_s {config.decoder_deadline_s} s exceeds the control period "
                             f"{1.0 / config.rate_hz:g} s: the tick would wait longer than it lasts")
        if emg is not None and config.emg_channels and not all(0 <= c < emg.channels for c in config.emg_channels):
            raise ValueError(f"emg_channels {config.emg_channels} name channels the EMG stream does not have (it "
                             f"sends {emg.channels} per frame): use indices 0..{emg.channels - 1}")
        if want is not None and features is None and tuple(want) != (config.window, n_in):
            raise ValueError(f"the decoder expects windows of shape {tuple(want)} but the loop gives "
                             f"({config.window}, {n_in}): set LoopConfig.window and emg_channels to match")
        self.actuator, self.encoders, self.log, self.cfg = actuator, encoders, log, config
        self.emg, self.aux, self.decoder, self.features = emg, aux, decoder, features
        self._stream = features if hasattr(features, "push") else None
        self._window: np.ndarray | None = None  # the streaming extractor's newest window
        self.gravity_fn = gravity_fn or (lambda q: np.zeros(3))
        self.q_ref = np.zeros(3) if reference_deg is None else np.asarray(reference_deg, float)
        now = time.monotonic()
        links = ["encoders"] + ["emg"] * (emg is not None) + ["aux"] * (aux is not None)
        self.watchdog = safety.Watchdog({k: config.timeout(k) for k in links}, now)
        self.q = np.full(3, np.nan)
        self.qd = np.zeros(3)
        self._enc_hist: list[tuple[np.ndarray, float]] = []  # (angles deg, board time s), unwrapped clock
        self._emg_buf = np.zeros((max(config.emg_buffer, config.window), n_in), np.float32)
        self._aux_buf = np.zeros((config.aux_buffer, aux.channels if aux else 0), np.float32)
        self._enc_buf = np.zeros((config.encoder_buffer, 3))
        self._emg_new = 0
        self._late = False
        self._beside = _Beside(self._infer) if decoder is not None else None
        self._unacked: list[tuple[int, float]] = []  # (sequence number, time sent) of commands not yet acknowledged
        self.ticks = 0
        self.stop_reason: str | None = None
        self._stopped_on: BaseException | None = None

    def _read_sensors(self, now: float) -> dict:
        """Take in every frame waiting; returns the raw samples (for the log)."""
        self._emg_power = (0, 0.0)
        raw = {"encoders": [], "emg": np.zeros((0, 0)), "aux": np.zeros((0, 0))}
        for f in self.encoders.receive():
            try:
                kind, (counts, micros) = boards.parse(f.payload)
            except ValueError:
                continue
            if kind != "encoders":
                continue
            q = boards.counts_to_deg(counts)
            raw["encoders"].append([*q, micros >> 16, micros & 0xFFFF])  # exact in float32
            t = micros * 1e-6
            if self._enc_hist:  # unwrap the board's 32-bit µs clock
                t = self._enc_hist[-1][1] + ((micros - self._enc_last_micros) % 2**32) * 1e-6
            self._enc_last_micros = micros
            self._enc_hist = [h for h in self._enc_hist if t - h[1] <= self.cfg.velocity_window_s] + [(q, t)]
            q0, t0 = self._enc_hist[0]
            if t > t0:
                self.qd = (q - q0) / (t - t0)
            self.q = q
            self.watchdog.kick("encoders", now)
        new_enc = np.array(raw["encoders"]).reshape(-1, 5)[:, :3]
        if len(new_enc):
            self._enc_buf = _push(self._enc_buf, new_enc)
        new_emg = np.zeros((0, self._emg_buf.shape[1]), np.float32)
        if self.emg is not None:
            x = raw["emg"] = self.emg.read()
            if len(x):
                if self.cfg.emg_channels:
                    x = x[:, list(self.cfg.emg_channels)]
                new_emg = x
                self._emg_buf = _push(self._emg_buf, x)
                self._emg_new += len(x)
                self._emg_power = (len(x), float(np.mean(np.square(x, dtype=np.float64))))
                self.watchdog.kick("emg", now)
        new_aux = np.zeros((0, self._aux_buf.shape[1]), np.float32)
        if self.aux is not None:
            x = raw["aux"] = self.aux.read()
            if len(x):
                new_aux = x
                self._aux_buf = _push(self._aux_buf, x)
                self.watchdog.kick("aux", now)
        if self._stream is not None and (len(new_emg) or len(new_aux) or len(new_enc)):
            # every tick's samples, EMG or none: the IMU and encoder frames of a tick without EMG (the TCP stream
            # arrives in bursts) would otherwise never reach the extractor, whose hold then runs ahead of them
            w = self._stream.push(new_emg, new_aux, new_enc)
            self._window = self._window if w is None else w
        return raw

    def _infer(self, emg, aux, enc) -> np.ndarray:
        if self._stream is not None:
            x = emg  # the streaming extractor's window
        else:
            x = self.features(emg, aux, enc) if self.features else emg[-self.cfg.window:]
        return np.asarray(self.decoder(x), np.float64).reshape(-1)

    def _decode(self) -> None:
        """Hand the decoder a new window when one is due and it is idle; take a result that is on time."""
        if self._beside is None:
            return
        if self._beside.busy:  # still on a late window: its result, when it comes, is dropped
            self._beside.poll()
            return
        if self._emg_new < self.cfg.hop:
            return
        if self._stream is not None and self._window is None:
            return  # the extractor's window is not full yet
        self._emg_new = 0
        if self._stream is not None:
            self._beside.submit(self._window, None, None)
        else:
            self._beside.submit(self._emg_buf, self._aux_buf, self._enc_buf)  # _push makes new arrays: no copy
        done, out = self._beside.poll(self.cfg.decoder_deadline_s)
        self._late = not done
        if done and out.size >= 3:
            self.q_ref = out[-3:]

    def _check_acks(self) -> None:
        for f in self.actuator.receive():
            try:
                kind, values = boards.parse(f.payload)
            except ValueError:
                continue
            seqs = [q for q, _ in self._unacked]
            if kind == "ack" and values[0] in seqs:
                del self._unacked[:seqs.index(values[0]) + 1]
        # more than max_unacked commands AND the oldest older than as many control periods: a burst of catch-up
        # ticks after the host was starved sends many commands at once, which is no sign of a silent board
        if (len(self._unacked) > self.cfg.max_unacked
                and time.monotonic() - self._unacked[0][1] > self.cfg.max_unacked / self.cfg.rate_hz):
            raise boards.AckLost(f"{getattr(self.actuator, 'port', 'the actuator')}: {len(self._unacked)} commands "
                                 f"unacknowledged (more than max_unacked={self.cfg.max_unacked}); the board is not "
                                 f"answering")

    def step(self) -> dict:
        """One tick. Any exception sends zero pressure first, logs the cause, then propagates."""
        try:
            return self._tick()
        except BaseException as e:
            self.stop_on(e)
            raise

    def _tick(self) -> dict:
        now = time.monotonic()
        self.log.check()
        self._check_acks()
        raw = self._read_sensors(now)
        self._decode()
        err = np.deg2rad(self.q_ref - self.q)
        cmd = self.cfg.kp * err - self.cfg.kd * np.deg2rad(self.qd) + self.gravity_fn(self.q)
        silent = self.watchdog.expired(now)
        why = None
        if silent:
            cmd, why = np.zeros(3), f"silent: {', '.join(silent)}"
        elif self._late:
            cmd, why = np.zeros(3), "decoder late"
        cmd, clamp_why = safety.clamp(cmd, self.q, self.qd, self.cfg.limits)
        why = why or clamp_why
        record = {"t": now, "tick": self.ticks, "q": self.q, "qd": self.qd, "q_ref": self.q_ref, "cmd": cmd,
                  "safety": why}
        if self.emg is not None:  # the EMG that arrived this tick: samples and their mean square (mV²)
            record["emg_n"], record["emg_ms"] = self._emg_power
        if hasattr(self.decoder, "version"):  # a decoder whose parameters are swapped while the loop runs
            record["decoder"] = self.decoder.version
        self.log.samples(self.ticks, raw)
        self.log.write(record)
        self._unacked.append((self.actuator.send(boards.pressure_payload(cmd)), time.monotonic()))
        self.ticks += 1
        return record

    def run(self, duration_s: float) -> str:
        """Tick at `rate_hz` for `duration_s`; returns "done" or why a lost device stopped the loop (after
        `safe_stop`); any other exception, Ctrl-C included, is re-raised after `safe_stop`."""
        period = 1.0 / self.cfg.rate_hz
        end = time.monotonic() + duration_s
        next_t = time.monotonic()
        try:
            while time.monotonic() < end:
                self.step()
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            return "done"
        except BaseException as e:
            reason = self.stop_on(e)
            if isinstance(e, DEVICE_FAULTS):
                return reason
            raise

    def stop_on(self, error: BaseException) -> str:
        """`safe_stop(error)` unless the loop has already stopped on this very exception; returns the reason."""
        if error is not self._stopped_on:
            self.safe_stop(error)
        return self.stop_reason

    def safe_stop(self, error: BaseException) -> str:
        """Zero pressure first (if the actuator still takes it), then the reason logged; returns the reason."""
        self._stopped_on = error
        reason = f"stopped: {type(error).__name__}: {error}"
        try:
            self.actuator.send(boards.pressure_payload(np.zeros(3)), urgent=True)
        except Exception as e:  # noqa: BLE001 - whatever the link says, the board's own timeout must vent
            reason += f" (zero command not sent: {e}; the actuator board's own timeout must vent)"
        self.stop_reason = reason
        self.log.write({"t": time.monotonic(), "tick": self.ticks, "event": reason})
        return reason


def _push(buf: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Ring-buffer append: the newest len(buf) rows of buf followed by x."""
    k = min(len(x), len(buf))
    return np.concatenate([buf[k:], x[-k:]]) if k else buf

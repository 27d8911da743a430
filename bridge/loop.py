"""The exoskeleton's control loop on the host: sensors → decoder → PD + gravity compensation → safety → boards.

Each tick (`step`, at `rate_hz`):
1. read every encoder frame (angles, board-clock velocity) and every EMG frame waiting (ring buffer of the
   decoder's window, e.g. 250 ms); kick the watchdog of each link that delivered;
2. every `hop` new EMG samples (30 in the study), run the decoder on the window → joint reference (3,) deg,
   timed: a decoder slower than `decoder_deadline_s` counts as late. The window is the last `window` EMG
   samples, or with `features` whatever `features(emg (emg_buffer, C), aux (aux_buffer, A), encoders
   (encoder_buffer, 3) deg)` makes of the buffered streams (newest sample last; timed with the decoder);
3. pressure = Kp (q_ref − q) − Kd q̇ + gravity_fn(q) (the study's Kp = 32, Kd = 4.5, psi per rad and per rad/s);
4. zero pressure while any link is silent past its timeout or the decoder was late; `safety.clamp` always;
5. log the tick (`LoopLog.write` + `commit`, fsync'ed: angles, velocity, reference, command, safety reason,
   the number of EMG samples that arrived and their mean square) with every raw sample that arrived in it
   (`LoopLog.samples`: encoder frames as 3 angles in deg + the board clock in µs split into its high and
   low 16 bits, EMG and AUX frames as the stream sent them), and only then send the command: nothing acted
   on is ever missing from the log.
A lost board (`LinkLost`) or EMG stream (`StreamLost`) ends the loop: zero pressure is sent if the actuator
link still works, the reason is logged, and `run` returns it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from bridge import boards, safety
from bridge.log import LoopLog
from bridge.trigno import StreamClient, StreamLost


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
    timeouts: tuple = (("encoders", 0.05), ("emg", 0.1), ("aux", 0.1))
    limits: safety.Limits = safety.Limits()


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
        if emg is not None and config.emg_channels and not all(0 <= c < emg.channels for c in config.emg_channels):
            raise ValueError(f"emg_channels {config.emg_channels} name channels the EMG stream does not have (it "
                             f"sends {emg.channels} per frame): use indices 0..{emg.channels - 1}")
        if want is not None and features is None and tuple(want) != (config.window, n_in):
            raise ValueError(f"the decoder expects windows of shape {tuple(want)} but the loop gives "
                             f"({config.window}, {n_in}): set LoopConfig.window and emg_channels to match")
        self.actuator, self.encoders, self.log, self.cfg = actuator, encoders, log, config
        self.emg, self.aux, self.decoder, self.features = emg, aux, decoder, features
        self.gravity_fn = gravity_fn or (lambda q: np.zeros(3))
        self.q_ref = np.zeros(3) if reference_deg is None else np.asarray(reference_deg, float)
        now = time.monotonic()
        links = {k: v for k, v in config.timeouts if k == "encoders" or (k == "emg" and emg is not None)
                 or (k == "aux" and aux is not None)}
        self.watchdog = safety.Watchdog(links, now)
        self.q = np.full(3, np.nan)
        self.qd = np.zeros(3)
        self._enc_hist: list[tuple[np.ndarray, float]] = []  # (angles deg, board time s), unwrapped clock
        self._emg_buf = np.zeros((max(config.emg_buffer, config.window), n_in), np.float32)
        self._aux_buf = np.zeros((config.aux_buffer, aux.channels if aux else 0), np.float32)
        self._enc_buf = np.zeros((config.encoder_buffer, 3))
        self._emg_new = 0
        self._late = False
        self.ticks = 0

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
        if raw["encoders"]:
            self._enc_buf = _push(self._enc_buf, np.array(raw["encoders"])[:, :3])
        if self.emg is not None:
            x = raw["emg"] = self.emg.read()
            if len(x):
                if self.cfg.emg_channels:
                    x = x[:, list(self.cfg.emg_channels)]
                self._emg_buf = _push(self._emg_buf, x)
                self._emg_new += len(x)
                self._emg_power = (len(x), float(np.mean(np.square(x, dtype=np.float64))))
                self.watchdog.kick("emg", now)
        if self.aux is not None:
            x = raw["aux"] = self.aux.read()
            if len(x):
                self._aux_buf = _push(self._aux_buf, x)
                self.watchdog.kick("aux", now)
        return raw

    def _decode(self) -> None:
        if self.decoder is None or self._emg_new < self.cfg.hop:
            return
        self._emg_new = 0
        t0 = time.perf_counter()
        x = (self.features(self._emg_buf, self._aux_buf, self._enc_buf) if self.features
             else self._emg_buf[-self.cfg.window:])
        out = np.asarray(self.decoder(x), np.float64).reshape(-1)
        self._late = time.perf_counter() - t0 > self.cfg.decoder_deadline_s
        self.q_ref = out[-3:] if out.size >= 3 else self.q_ref

    def step(self) -> dict:
        now = time.monotonic()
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
        self.log.commit()
        self.actuator.send(boards.pressure_payload(cmd))
        self.actuator.receive()  # acknowledgements (counted by the decoder's stats)
        self.ticks += 1
        return record

    def run(self, duration_s: float) -> str:
        """Tick at `rate_hz` for `duration_s`; returns "done" or why the loop stopped."""
        period = 1.0 / self.cfg.rate_hz
        end = time.monotonic() + duration_s
        next_t = time.monotonic()
        try:
            while time.monotonic() < end:
                self.step()
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            return "done"
        except (boards.LinkLost, StreamLost) as e:
            return self.safe_stop(e)

    def safe_stop(self, error: Exception) -> str:
        """After a lost link: zero pressure if the actuator still answers, the reason logged and returned."""
        reason = f"stopped: {error}"
        try:
            self.actuator.send(boards.pressure_payload(np.zeros(3)))
        except boards.LinkLost:
            reason += " (actuator unreachable: its board's own timeout must vent)"
        self.log.write({"t": time.monotonic(), "tick": self.ticks, "event": reason})
        self.log.commit()
        return reason


def _push(buf: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Ring-buffer append: the newest len(buf) rows of buf followed by x."""
    k = min(len(x), len(buf))
    return np.concatenate([buf[k:], x[-k:]]) if k else buf

"""Detection time and time to zero output of every fault the bridge handles, measured against simulated boards
on pty pairs (the figures of docs/bridge.md's fault table).

For each fault, `--repeats` times: a 100 Hz `ControlLoop` (default `LoopConfig`) pushes non-zero pressure, the
fault is injected at a known time, and three instants are taken on this machine's monotonic clock:
    fault     the injection (the raise, the stall, the start of the slow call, ...)
    decided   the host acts: `safe_stop` entered, or the first zero command handed to the link
    zero      the simulated actuator board applies zero pressure (its `applied` record)
detection = decided − fault, time to zero = zero − decided; both in ms, median and max over the repeats, and in
control periods. The tick jitter (period p99 and max over `--jitter-s` of ticking) is printed too: the
actuator firmware's command timeout must sit above it.

    python benchmarks/bridge_faults.py [--repeats 10]
"""

from __future__ import annotations

import _thread
import argparse
import errno
import pathlib
import socket
import tempfile
import threading
import time

import numpy as np

from bridge import boards, log, stim, trigno
from bridge.loop import ControlLoop, LoopConfig

REF = np.array([30.0, 20.0, 60.0])
PERIOD = 1.0 / LoopConfig().rate_hz


class Rig:
    def __init__(self, tmp: pathlib.Path, **loop_kw):
        self.act = boards.SimulatedBoard("actuator")
        self.enc = boards.SimulatedBoard("encoder", lambda: np.array([10.0, 5.0, 20.0]), rate_hz=500)
        self.a, self.e = boards.BoardLink(self.act.port), boards.BoardLink(self.enc.port)
        self.lg = log.LoopLog(tmp / f"loop{time.monotonic_ns()}.jsonl")
        self.zero_sent: list[float] = []
        send = self.a.send

        def spy(payload, **kw):
            if not np.any(boards.parse(payload)[1][0]):
                self.zero_sent.append(time.monotonic())
            return send(payload, **kw)

        self.a.send = spy
        self.emg_base = self.emg = None
        if loop_kw.get("decoder") is not None:
            self.emg_base = trigno.SimulatedBase(lambda n: np.full((n, 16), 0.1, np.float32))
            self.emg = loop_kw["emg"] = trigno.StreamClient("127.0.0.1", self.emg_base.port)
            loop_kw["config"] = LoopConfig(window=48)
        self.loop = ControlLoop(self.a, self.e, self.lg, reference_deg=REF, **loop_kw)
        self.stop_at: list[float] = []
        stop = self.loop.safe_stop

        def timed_stop(error):
            self.stop_at.append(time.monotonic())
            return stop(error)

        self.loop.safe_stop = timed_stop

    def decided(self, fault: float) -> float:
        return min([t for t in self.zero_sent + self.stop_at if t >= fault], default=np.nan)

    def zero(self, after: float, wait_s: float = 1.0) -> float:
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            z = [t for t, p in self.act.applied if t >= after and not np.any(p)]
            if z:
                return z[0]
            time.sleep(0.002)
        return np.nan

    def close(self):
        self.lg.close()
        for c in (self.a, self.e, self.emg, self.emg_base):
            if c is not None:
                c.close()
        for b in (self.act, self.enc):
            b.unplug()


def _run_expecting(rig: Rig, seconds: float, exc=()):
    try:
        return rig.loop.run(seconds)
    except exc:
        return "raised"


def exception_in_tick(tmp):
    calls, fault = [], []

    def gravity(q):
        calls.append(1)
        if len(calls) == 30:
            fault.append(time.monotonic())
            raise RuntimeError("XLA error")
        return np.zeros(3)

    rig = Rig(tmp, gravity_fn=gravity)
    _run_expecting(rig, 2.0, RuntimeError)
    return rig, fault[0]


def ctrl_c_between_ticks(tmp):
    rig = Rig(tmp)
    fault = []
    threading.Timer(0.3, lambda: fault.append(time.monotonic()) or _thread.interrupt_main()).start()
    _run_expecting(rig, 2.0, KeyboardInterrupt)
    return rig, fault[0]


def disk_full(tmp):
    rig = Rig(tmp)
    real, fault = log.os.fsync, []

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    def inject():
        fault.append(time.monotonic())
        log.os.fsync = full

    threading.Timer(0.3, inject).start()
    try:
        rig.loop.run(2.0)
    finally:
        log.os.fsync = real
    return rig, fault[0]


def encoder_stall(tmp):
    rig = Rig(tmp)
    fault = []
    threading.Timer(0.3, lambda: fault.append(time.monotonic()) or rig.enc.stall()).start()
    rig.loop.run(0.5)
    return rig, fault[0]


def slow_decoder(tmp):
    fault = []

    def decoder(w):
        if len(fault) == 0 and decoder.calls == 10:
            fault.append(time.monotonic())
            time.sleep(0.5)
        decoder.calls += 1
        return REF

    decoder.calls = 0
    rig = Rig(tmp, decoder=decoder)
    rig.loop.run(0.6)
    return rig, fault[0]


def actuator_silent(tmp):
    rig = Rig(tmp)
    fault = []
    threading.Timer(0.3, lambda: fault.append(time.monotonic()) or rig.act.stall()).start()
    rig.loop.run(2.0)
    return rig, fault[0]


def host_stops_sending(tmp):
    """The host process dies or hangs: the firmware's own timeout vents."""
    rig = Rig(tmp)
    rig.loop.run(0.3)
    return rig, time.monotonic()  # the last command went out within the tick before


FAULTS = {
    "exception in a tick (XLA error from the gravity model)": exception_in_tick,
    "Ctrl-C between ticks": ctrl_c_between_ticks,
    "disk full (log fsync fails)": disk_full,
    "encoder stream stalls": encoder_stall,
    "one 0.5 s decoder call": slow_decoder,
    "actuator stops acknowledging (and applying)": actuator_silent,
    "host stops sending (killed, hung): firmware timeout": host_stops_sending,
}


def stim_trickle(repeats: int) -> list[float]:
    """Child node: last valid message → off, while one byte every 50 ms keeps arriving."""
    out = []
    for _ in range(repeats):
        node = stim.ChildNode()
        sock = socket.create_connection(("127.0.0.1", node.port))
        sock.sendall(stim.Command(1, True).pack())
        while not node.on:
            time.sleep(0.001)
        t_last = node.log[-1][0]
        while node.on:
            sock.sendall(b"\x00")
            time.sleep(0.05)
        out.append([t for t, why in node.log if why == "timeout"][0] - t_last)
        sock.close()
        node.close()
    return out


def jitter(seconds: float) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as d:
        rig = Rig(pathlib.Path(d))
        rig.loop.run(seconds)
        rig.lg.flush()
        t = np.array([r["t"] for r in log.read(rig.lg.path) if "cmd" in r])
        rig.close()
    dt = np.diff(t)
    return float(np.percentile(dt, 99)), float(dt.max())


def _fmt(x) -> str:
    x = np.asarray(x, float)
    return f"{1e3 * np.nanmedian(x):.1f} / {1e3 * np.nanmax(x):.1f} ms ({np.nanmax(x) / PERIOD:.2f} periods)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--jitter-s", type=float, default=5.0)
    args = ap.parse_args()
    print("| fault | detection (median / max) | time to zero (median / max) |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for name, inject in FAULTS.items():
            det, zero = [], []
            for _ in range(args.repeats):
                rig, fault = inject(pathlib.Path(d))
                if inject is host_stops_sending:
                    decided = fault
                else:
                    decided = rig.decided(fault)
                z = rig.zero(decided if np.isfinite(decided) else fault)
                det.append(decided - fault)
                zero.append(z - decided)
                rig.close()
            print(f"| {name} | {_fmt(det)} | {_fmt(zero)} |", flush=True)
    print(f"| stimulator: parent silent, one byte per 50 ms | {_fmt(stim_trickle(args.repeats))} "
          f"(timeout {stim.ChildNode.__init__.__defaults__[1]} s) | node off at detection |")
    p99, worst = jitter(args.jitter_s)
    print(f"\ntick period at {1 / PERIOD:g} Hz over {args.jitter_s:g} s: p99 {1e3 * p99:.1f} ms, "
          f"max {1e3 * worst:.1f} ms; actuator firmware command timeout {1e3 * boards.COMMAND_TIMEOUT_S:g} ms")


if __name__ == "__main__":
    main()

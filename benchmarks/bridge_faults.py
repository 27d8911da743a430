"""Detection time and time to zero output of every fault the bridge handles, measured against simulated boards
on pty pairs (the figures of docs/bridge.md's fault table).

For each fault, `--repeats` times: a 100 Hz `ControlLoop` (default `LoopConfig`) pushes non-zero pressure, the
fault is injected at a known time, and three instants are taken on this machine's monotonic clock:
    fault     the injection (the raise, the stall, the cut line; for the slow decoder the hand-over of the
              window whose call is slow; for a host that stops sending, its last command's write)
    decided   the host acts: `safe_stop` entered, or the first zero command handed to the link
    zero      the simulated actuator board applies zero pressure (its `applied` record, taken by the board's
              thread when it reads the command)
detection = decided − fault, time to zero = zero − decided; both in ms, median and max over the repeats, and in
control periods. Where the board's firmware acts before the host (it stops acting on commands; the host stops
sending), its vent is timed from its own last applied command, or from the host's last command, instead; a
frozen board can be zeroed by neither (the runs that ended with its output still on are counted). The slow
decoder's detection is also split into the tick's deadline wait (hand-over to the wait giving up:
`decoder_deadline_s` plus the tick thread's wake-up) and the rest of the tick up to the zero command. The tick
jitter (period p99 and max over `--jitter-s` of ticking, and the ticks zeroed for a silent encoder stream) is
printed too: the actuator firmware's command timeout must sit above it.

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
        self.zero_sent: list[float] = []  # when each zero command was handed to the link
        self.sent: list[float] = []  # when each command's write returned
        send = self.a.send

        def spy(payload, **kw):
            if not np.any(boards.parse(payload)[1][0]):
                self.zero_sent.append(time.monotonic())
            seq = send(payload, **kw)
            self.sent.append(time.monotonic())
            return seq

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
        """When the board applied zero at or after `after`; `after` itself if it was already at zero then."""
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            before = [p for t, p in self.act.applied if t < after]
            if before and not np.any(before[-1]):
                return after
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


def _at_tick(n, action, raise_after=None):
    """A gravity model (called once per tick) that runs `action()` in tick n and records when (a fault at a known
    tick); `raise_after` is raised there after that."""
    calls, at = [], []

    def fn(q):
        calls.append(1)
        if len(calls) == n:
            at.append(time.monotonic())
            action()
            if raise_after is not None:
                raise raise_after
        return np.zeros(3)

    return fn, at


def _host_acts(rig: Rig, fault: float) -> dict:
    decided = rig.decided(fault)
    return {"detection": decided - fault, "zero": rig.zero(decided) - decided}


def exception_in_tick(tmp):
    gravity, fault = _at_tick(30, lambda: None, RuntimeError("XLA error"))
    rig = Rig(tmp, gravity_fn=gravity)
    try:
        rig.loop.run(2.0)
    except RuntimeError:
        pass
    return rig, _host_acts(rig, fault[0])


def ctrl_c_between_ticks(tmp):
    rig = Rig(tmp)
    fault = []
    threading.Timer(0.3, lambda: fault.append(time.monotonic()) or _thread.interrupt_main()).start()
    try:
        rig.loop.run(2.0)
    except KeyboardInterrupt:
        pass
    return rig, _host_acts(rig, fault[0])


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
    return rig, _host_acts(rig, fault[0])


def encoder_stall(tmp):
    rig = Rig(tmp)
    fault = []
    threading.Timer(0.3, lambda: fault.append(time.monotonic()) or rig.enc.stall()).start()
    rig.loop.run(0.5)
    return rig, _host_acts(rig, fault[0])


def slow_decoder(tmp):
    """Fault: the hand-over of the window whose call takes 0.5 s. The tick waits `decoder_deadline_s` for the
    result, then commands zero ("decoder late")."""
    handed, gave_up, slow = [], [], []

    def decoder(w):
        if not slow and decoder.calls == 10:
            slow.append(handed[-1])
            time.sleep(0.5)
        decoder.calls += 1
        return REF

    decoder.calls = 0
    rig = Rig(tmp, decoder=decoder)
    beside = rig.loop._beside
    submit, poll = beside.submit, beside.poll

    def timed_submit(*args):
        handed.append(time.monotonic())
        return submit(*args)

    def timed_poll(wait_s=0.0):
        done, out = poll(wait_s)
        if wait_s > 0 and not done:
            gave_up.append(time.monotonic())
        return done, out

    beside.submit, beside.poll = timed_submit, timed_poll
    rig.loop.run(0.6)
    fault = slow[0]
    out = _host_acts(rig, fault)
    out["wait"] = min(t for t in gave_up if t >= fault) - fault
    out["rest"] = out["detection"] - out["wait"]
    return rig, out


def ack_lost(tmp):
    """The board → host line breaks: the board goes on applying commands, the host gets no acks."""
    rig = Rig(tmp)
    gravity, fault = _at_tick(30, rig.act.cut_return)
    rig.loop.gravity_fn = gravity
    rig.loop.run(2.0)
    out = _host_acts(rig, fault[0])
    out["vents"] = rig.act.vents
    return rig, out


def actuator_stalled(tmp):
    """The board stops acting on commands (and so acknowledging them): its firmware timeout vents, timed from its
    last applied command, before the host's ack check stops the loop."""
    rig = Rig(tmp)
    gravity, fault = _at_tick(30, rig.act.stall)
    rig.loop.gravity_fn = gravity
    rig.loop.run(2.0)
    decided = rig.decided(fault[0])
    vent = rig.zero(fault[0])
    return rig, {"detection": decided - fault[0], "vent": vent - rig.act.last_command_at, "zero": vent - decided}


def actuator_frozen(tmp):
    """The firmware freezes (reads nothing, acknowledges nothing, keeps its output): the host stops; no zero it
    sends can arrive, and the simulated board has no watchdog of its own (a real one needs a hardware watchdog)."""
    rig = Rig(tmp)
    gravity, fault = _at_tick(30, rig.act.hang)
    rig.loop.gravity_fn = gravity
    reason = rig.loop.run(2.0)
    decided = rig.decided(fault[0])
    return rig, {"detection": decided - fault[0], "still_on": bool(np.any(rig.act.pressure)), "reason": reason}


def host_stops_sending(tmp):
    """The host process dies or hangs (run returns without a safe stop): the firmware's own timeout vents, timed
    from the host's last command."""
    rig = Rig(tmp)
    rig.loop.run(0.3)
    last = rig.sent[-1]
    return rig, {"vent": rig.zero(last) - last}


FAULTS = {
    "exception in a tick (XLA error from the gravity model)": exception_in_tick,
    "Ctrl-C between ticks": ctrl_c_between_ticks,
    "disk full (log fsync fails)": disk_full,
    "encoder stream stalls": encoder_stall,
    "one 0.5 s decoder call": slow_decoder,
    "actuator's acks lost (return line cut; it goes on applying)": ack_lost,
    "actuator stops acting on commands (and acknowledging)": actuator_stalled,
    "actuator firmware frozen (reads nothing)": actuator_frozen,
    "host stops sending (killed, hung)": host_stops_sending,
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


def jitter(seconds: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        rig = Rig(pathlib.Path(d))
        rig.loop.run(seconds)
        rig.lg.flush()
        ticks = [r for r in log.read(rig.lg.path) if "cmd" in r]
        rig.close()
    dt = np.diff([r["t"] for r in ticks])
    return {"p99": float(np.percentile(dt, 99)), "max": float(dt.max()), "ticks": len(ticks),
            "over_1.5": int(np.sum(dt > 1.5 * PERIOD)),
            "silent": sum(r["safety"] == "silent: encoders" for r in ticks)}


def _fmt(x) -> str:
    x = np.asarray(x, float)
    if np.isnan(x).any():
        return f"{np.isnan(x).sum()} of {len(x)} not measured"
    return f"{1e3 * np.median(x):.1f} / {1e3 * np.max(x):.1f} ms ({np.max(x) / PERIOD:.2f} periods)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--jitter-s", type=float, default=5.0)
    args = ap.parse_args()
    print(f"{args.repeats} repeats; median / max (max in control periods of {1e3 * PERIOD:g} ms)\n")
    print("| fault | detection | time to zero | note |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for name, inject in FAULTS.items():
            runs = []
            for _ in range(args.repeats):
                rig, out = inject(pathlib.Path(d))
                rig.close()
                runs.append(out)
            m = {k: [r[k] for r in runs] for k in runs[0]}
            if inject is host_stops_sending:
                row = f"— | firmware vents {_fmt(m['vent'])} after the host's last command |"
            elif inject is actuator_stalled:
                row = (f"{_fmt(m['detection'])} | 0 (already vented) | firmware vented "
                       f"{_fmt(m['vent'])} after its last applied command, {_fmt(-np.asarray(m['zero']))} before the "
                       f"host's detection")
            elif inject is actuator_frozen:
                causes = sorted({r.split(":")[1].strip() for r in m["reason"]})
                row = (f"{_fmt(m['detection'])} ({', '.join(causes)}) | not reachable: the board reads nothing | "
                       f"output still on after the stop in {sum(m['still_on'])} of {len(runs)}")
            else:
                row = f"{_fmt(m['detection'])} | {_fmt(m['zero'])} |"
            if inject is slow_decoder:
                row += (f" deadline wait {_fmt(m['wait'])} (decoder_deadline_s "
                        f"{1e3 * LoopConfig().decoder_deadline_s:g} ms), rest of the tick {_fmt(m['rest'])}")
            if inject is ack_lost:
                row += f" firmware vents: {sum(m['vents'])}"
            print(f"| {name} | {row} |", flush=True)
    print(f"| stimulator: parent silent, one byte per 50 ms | {_fmt(stim_trickle(args.repeats))} "
          f"(timeout {stim.ChildNode.__init__.__defaults__[1]} s) | node off at detection | |")
    j = jitter(args.jitter_s)
    print(f"\ntick period at {1 / PERIOD:g} Hz over {args.jitter_s:g} s ({j['ticks']} ticks): p99 "
          f"{1e3 * j['p99']:.1f} ms, max {1e3 * j['max']:.1f} ms, {j['over_1.5']} periods over 1.5x; "
          f"{j['silent']} ticks zeroed as 'silent: encoders'; actuator firmware command timeout "
          f"{1e3 * boards.COMMAND_TIMEOUT_S:g} ms")


if __name__ == "__main__":
    main()

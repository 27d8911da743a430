"""Fault injection against the bridge's control loop (simulated boards on pty pairs): every fault ends at zero
pressure, sent before its cause is logged, within the bounds docs/bridge.md states (measured there by
benchmarks/bridge_faults.py; the checks here count ticks and commands, with wide margins on any time, except the
contract's own bound on the host's zero reaching a board that still reads: one control period)."""

import errno
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import boards, log, safety, trigno
from bridge.loop import ControlLoop, LoopConfig

REF = np.array([30.0, 20.0, 60.0])


@pytest.fixture
def rig(tmp_path):
    """(actuator board, encoder board, actuator link, encoder link, log, log path, order of sends and log
    events); the encoders read a fixed pose away from the reference, so every healthy command is non-zero."""
    act = boards.SimulatedBoard("actuator")
    enc = boards.SimulatedBoard("encoder", lambda: np.array([10.0, 5.0, 20.0]), rate_hz=500)
    a, e = boards.BoardLink(act.port), boards.BoardLink(enc.port)
    path = tmp_path / "loop.jsonl"
    lg = log.LoopLog(path)
    order = []
    send, write = a.send, lg.write

    def spy_send(payload, **kw):
        order.append(("send", boards.parse(payload)[1][0]))
        return send(payload, **kw)

    def spy_write(record):
        if "event" in record:
            order.append(("event", record["event"]))
        write(record)

    a.send, lg.write = spy_send, spy_write
    yield act, enc, a, e, lg, path, order
    for link in (a, e):
        link.close()
    for b in (act, enc):
        try:
            b.unplug()
        except OSError:
            pass


def _at_tick(n, action):
    """A gravity model (called once per tick) that runs `action()` in tick n and records when: the fault lands at
    a known tick whatever the load, where a timer thread could fire ticks late."""
    calls, at = [], []

    def fn(q):
        calls.append(1)
        if len(calls) == n:
            action()
            at.append(time.monotonic())
        return np.zeros(3)

    return fn, at


def _commands_at_board(act):
    return [boards.parse(f.payload)[1][0] for f in act.received if f.payload[:1] == b"P"]


def _wait(cond, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        time.sleep(0.002)
    return cond()


def _assert_stopped_at_zero(act, order, lg, path, cause):
    """Zero pressure at the board, the zero command sent before the event was logged, the cause in the log."""
    assert _wait(lambda: not np.any(act.pressure)), act.pressure
    sends = [i for i, (k, _) in enumerate(order) if k == "send"]
    events = [i for i, (k, _) in enumerate(order) if k == "event"]
    assert events and sends and sends[-1] < events[-1], order[-4:]
    assert not np.any(order[sends[-1]][1])  # the last command sent is the zero
    assert any(np.any(c) for c in _commands_at_board(act))  # the loop was pushing before the fault
    getattr(lg, "flush", getattr(lg, "commit", None))()
    assert cause in log.read(path)[-1]["event"]


class _Boom(RuntimeError):
    pass


def _goes_bad(n, bad):
    """A gravity model that works n - 1 times, then raises `bad` (an exception) or returns it (a wrong shape)."""
    calls = []

    def fn(q):
        calls.append(1)
        if len(calls) < n:
            return np.zeros(3)
        if isinstance(bad, BaseException):
            raise bad
        return bad

    return fn


@pytest.mark.parametrize("make_fault, cause", [
    (lambda: {"gravity_fn": _goes_bad(20, _Boom("XLA: RESOURCE_EXHAUSTED"))}, "RESOURCE_EXHAUSTED"),
    (lambda: {"gravity_fn": _goes_bad(20, np.zeros(2))}, "broadcast"),  # a wrong-shaped gravity model
    (lambda: {"gravity_fn": _goes_bad(20, KeyboardInterrupt())}, "KeyboardInterrupt"),  # Ctrl-C inside a tick
    (lambda: {"decoder": "raises"}, "decoder exploded"),
])
def test_any_exception_in_a_tick_sends_zero_first_then_logs_the_cause(rig, make_fault, cause):
    act, enc, a, e, lg, path, order = rig
    kw = make_fault()
    base = emg = None
    if kw.get("decoder") == "raises":
        base = trigno.SimulatedBase(lambda n: np.full((n, 16), 0.1, np.float32))
        emg = trigno.StreamClient("127.0.0.1", base.port)
        calls = []

        def decoder(w):
            calls.append(1)
            if len(calls) > 3:
                raise _Boom("decoder exploded")
            return REF

        kw = {"decoder": decoder, "emg": emg}
    loop = ControlLoop(a, e, lg, LoopConfig(window=48, hop=30), reference_deg=REF, **kw)
    with pytest.raises((_Boom, ValueError, KeyboardInterrupt)):
        loop.run(5.0)
    assert loop.ticks < 400
    _assert_stopped_at_zero(act, order, lg, path, cause)
    if emg is not None:
        emg.close()
        base.close()


def test_ctrl_c_between_ticks_stops_at_zero(rig, monkeypatch):
    """Ctrl-C lands in the sleep between ticks, as it mostly does: here in the 10th sleep, at a known tick rather
    than by a timer thread (which a loaded host fires late, after the loop may have stopped for another reason)."""
    import bridge.loop

    act, enc, a, e, lg, path, order = rig
    loop = ControlLoop(a, e, lg, reference_deg=REF)

    class Clock:  # the loop's `time`, whose 10th sleep is interrupted
        monotonic = staticmethod(time.monotonic)
        sleeps = 0

        def sleep(self, s):
            Clock.sleeps += 1
            if Clock.sleeps == 10:
                raise KeyboardInterrupt
            time.sleep(s)

    monkeypatch.setattr(bridge.loop, "time", Clock())
    with pytest.raises(KeyboardInterrupt):
        loop.run(5.0)
    assert loop.ticks == 10
    _assert_stopped_at_zero(act, order, lg, path, "KeyboardInterrupt")


def test_full_disk_stops_the_loop_at_zero_without_delaying_a_tick(rig, monkeypatch):
    act, enc, a, e, lg, path, order = rig
    loop = ControlLoop(a, e, lg, reference_deg=REF)
    assert loop.run(0.2) == "done"
    real_fsync = log.os.fsync

    def slow(fd):  # a disk that takes 0.4 s per sync
        time.sleep(0.4)
        real_fsync(fd)

    monkeypatch.setattr(log.os, "fsync", slow)
    n0 = loop.ticks
    assert loop.run(0.6) == "done"
    assert loop.ticks - n0 > 0.5 * 60  # the ticks went on while the disk was slow (before: 2, each waiting 0.4 s)

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(log.os, "fsync", full)
    reason = loop.run(5.0)
    assert "No space left" in reason and loop.ticks < 200
    monkeypatch.setattr(log.os, "fsync", real_fsync)
    _assert_stopped_at_zero(act, order, lg, path, "No space left")


def test_stalled_encoders_are_caught_within_two_control_periods(rig):
    act, enc, a, e, lg, path, order = rig
    gravity, stalled = _at_tick(30, enc.stall)
    loop = ControlLoop(a, e, lg, reference_deg=REF, gravity_fn=gravity)
    bound = 2 / loop.cfg.rate_hz  # the contract's: a stalled stream is caught within two control periods
    assert loop.watchdog.timeouts["encoders"] <= bound  # before: 50 ms, 5 ticks of commands on the stale angle
    loop.run(0.8)
    lg.flush()
    ticks = [r for r in log.read(path) if "cmd" in r]
    fed = set(log.read_samples(path)["encoders"][0].tolist())  # the ticks that read an encoder frame
    after = [r for r in ticks if r["t"] > stalled[0]]
    fed_after = [r for r in after if r["tick"] in fed]
    assert len(after) >= 5 and len(fed_after) <= 2  # frames in flight at the stall reach the next tick at most
    last_fed = max(r["t"] for r in ticks if r["tick"] in fed)
    # load-proof (tick times, not counts: a starved loop catches up with ticks closer than a period): no command
    # after the stall was computed on an encoder reading older than the bound, and every later tick is zero
    pushing = [r for r in after if np.any(r["cmd"])]
    assert all(r["t"] - last_fed <= bound for r in pushing), [(r["t"] - last_fed, r["safety"]) for r in pushing]
    late = [r for r in after if r["t"] - last_fed > bound]
    assert late and all(r["safety"] == "silent: encoders" and not np.any(r["cmd"]) for r in late)
    assert _wait(lambda: not np.any(act.pressure)), act.pressure


def test_a_slow_decoder_call_costs_one_safe_tick_not_its_duration(rig):
    act, enc, a, e, lg, path, order = rig
    base = trigno.SimulatedBase(lambda n: np.full((n, 16), 0.1, np.float32))
    emg = trigno.StreamClient("127.0.0.1", base.port)
    calls, slow = [], []

    def decoder(w):
        calls.append(1)
        if len(calls) == 5:
            slow.append(time.monotonic())
            time.sleep(0.5)
            slow.append(time.monotonic())
        return REF

    loop = ControlLoop(a, e, lg, LoopConfig(window=48), emg=emg, decoder=decoder, reference_deg=REF)
    loop.run(1.2)
    lg.flush()
    ticks = [r for r in log.read(path) if "cmd" in r]
    during = [r for r in ticks if slow[0] < r["t"] < slow[1]]
    # the loop kept ticking through the call (before: no command for 505 ms; here 50 ticks at 100 Hz, and a loop
    # starved by other processes catches up), each of those ticks at zero: "decoder late", or "silent: emg" where
    # a starved EMG stream missed its 20 ms
    assert len(during) >= 10, len(during)
    assert all(not np.any(r["cmd"]) and r["safety"] for r in during)
    assert any(r["safety"] == "decoder late" for r in during)
    late = [r for r in ticks if r["safety"] == "decoder late"]  # a loaded host may make other calls late too
    assert all(not np.any(r["cmd"]) for r in late)
    assert any(np.any(r["cmd"]) for r in ticks if r["t"] > slow[1])  # and the loop came back
    emg.close()
    base.close()


def test_an_actuator_that_stops_acknowledging_stops_the_loop_and_its_firmware_vents(rig):
    act, enc, a, e, lg, path, order = rig
    at_stall = []
    gravity, stalled = _at_tick(10, lambda: at_stall.append(act.pressure.copy()) or act.stall())  # early: a
    # starved host could lose acks to load before a late stall
    loop = ControlLoop(a, e, lg, reference_deg=REF, gravity_fn=gravity)
    reason = loop.run(5.0)
    assert "unacknowledged" in reason
    lg.flush()
    after = [r for r in log.read(path) if "cmd" in r and r["t"] > stalled[0]]
    # AckLost needs more than max_unacked commands unacknowledged, the oldest older than as many periods: a
    # loaded host's catch-up burst may send more commands in that time, but none later than it (the last tick
    # or two excepted, which may come late on a starved host)
    window_s = (loop.cfg.max_unacked + 1) / loop.cfg.rate_hz
    late = [r["t"] - stalled[0] for r in after if r["t"] - stalled[0] > window_s]
    assert after and len(late) <= 2, (len(after), late)
    assert _wait(lambda: not np.any(act.pressure), act.command_timeout_s + 1.0)
    if not np.any(at_stall[0]):
        return  # a loaded host's stream timeouts had zeroed the command before the stall: nothing to vent
    assert act.vents >= 1
    vent_t = act.applied[-1][0]
    assert vent_t - stalled[0] < act.command_timeout_s + 0.3  # the firmware's own timeout (docs/bridge.md
    # measures it); a wide margin for a board thread starved by a loaded host


def test_an_actuator_whose_acks_are_lost_stops_the_loop_and_the_hosts_zero_reaches_it(rig):
    """The board → host line breaks: the board goes on applying commands, only its acks are lost, so the zero
    must come from the host, within one control period of its detection."""
    act, enc, a, e, lg, path, order = rig
    gravity, cut = _at_tick(3, act.cut_return)  # early: a starved host could lose acks to load before a late cut
    loop = ControlLoop(a, e, lg, reference_deg=REF, gravity_fn=gravity)
    stop, send, detected, zero_sent = loop.safe_stop, a.send, [], []

    def timed_stop(error):
        detected.append((time.monotonic(), error, act.vents))
        return stop(error)

    def timed_send(payload, **kw):
        if detected and not zero_sent:
            zero_sent.append(time.monotonic())  # handed to the link (the board may read it before send returns)
        return send(payload, **kw)

    loop.safe_stop, a.send = timed_stop, timed_send
    reason = loop.run(5.0)
    assert cut, f"the loop stopped before the fault ({reason})"
    assert "unacknowledged" in reason and len(detected) == 1
    t_detect, error, vents = detected[0]
    assert isinstance(error, boards.AckLost)
    lg.flush()
    after = [r for r in log.read(path) if "cmd" in r and r["t"] > cut[0]]
    assert len(after) <= loop.cfg.max_unacked + 2  # detected within max_unacked + 1 ticks of the cut
    _assert_stopped_at_zero(act, order, lg, path, "AckLost")  # the zero sent first, no tick after detection
    assert act.cut_frames >= loop.cfg.max_unacked  # the board went on applying (and acking into the cut line)
    assert act.vents == vents  # the zero after detection is the host's, not the firmware's
    t_zero, period = act.applied[-1][0], 1 / loop.cfg.rate_hz  # the board's clock when it read the zero
    assert t_detect <= zero_sent[0]
    if t_zero < zero_sent[0]:  # already at zero: a loaded host's stream timeouts zeroed the last commands
        assert not any(np.any(r["cmd"]) for r in log.read(path) if "cmd" in r and r["t"] >= t_zero - period)
    elif t_zero - t_detect > period:  # only a starved process (host and board threads alike) may take longer:
        # then the board applied the zero in its first pass after the write (one more pass may have read just
        # before it landed), and the write came at detection
        between = [t for t in act.passes if zero_sent[0] <= t < t_zero]
        assert len(between) <= 2 and zero_sent[0] - t_detect <= period, (t_zero - t_detect, len(between))


def test_a_board_that_stops_reading_never_blocks_a_send():
    act = boards.SimulatedBoard("actuator")
    link = boards.BoardLink(act.port)
    act.hang()
    t0, sends = time.monotonic(), 0
    with pytest.raises(boards.LinkLost, match="stopped reading"):
        for _ in range(20000):
            link.send(boards.pressure_payload(np.ones(3)))
            sends += 1
    assert time.monotonic() - t0 < 2.0 and sends > 10  # before: each send waited 0.5 s once the pty was full
    link.close()
    act.unplug()


def test_the_actuator_firmware_vents_when_commands_stop():
    act = boards.SimulatedBoard("actuator", command_timeout_s=0.05)
    link = boards.BoardLink(act.port)
    link.send(boards.pressure_payload([5.0, -3.0, 2.0]))
    assert _wait(lambda: np.any(act.pressure))
    t_on = act.applied[-1][0]
    assert _wait(lambda: not np.any(act.pressure))
    assert act.applied[-1][0] - t_on >= 0.05 and act.vents == 1
    with pytest.raises(ValueError, match="command_timeout_s"):
        boards.SimulatedBoard("actuator", command_timeout_s=math.nan)
    link.close()
    act.unplug()


bad_number = st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 1e39])


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["max_pressure_psi", "margin_deg", "max_velocity_dps", "joint_lo", "joint_hi"]), bad_number)
def test_limits_refuse_values_that_would_disable_them(field, value):
    if field in ("joint_lo", "joint_hi"):
        lim = list(getattr(safety.Limits(), field + "_deg"))
        lim[1] = value
        if field == "joint_lo" and value in (-1.0, 0.0):
            lim[1] = 160.0  # above the joint's upper limit
        kw = {field + "_deg": tuple(lim)}
    elif field == "margin_deg" and value == 0.0:
        kw = {"margin_deg": 80.0}  # more than half of a joint's range: every angle would be 'at the limit'
    else:
        kw = {field: value}
    with pytest.raises(ValueError):
        safety.Limits(**kw)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["rate_hz", "decoder_deadline_s", "velocity_window_s", "kp", "kd", "timeout"]),
       st.sampled_from([math.nan, math.inf, -1.0]))
def test_loop_settings_refuse_nan_inf_and_negative_values(field, value):
    kw = {"timeouts": (("encoders", value),)} if field == "timeout" else {field: value}
    with pytest.raises(ValueError):
        LoopConfig(**kw)
    with pytest.raises(ValueError, match="positive and finite"):
        safety.Watchdog({"encoders": value}, 0.0)


def test_settings_refused_with_what_is_wrong():
    with pytest.raises(ValueError, match="exceeds the control period"):
        ControlLoop(None, None, None, LoopConfig(rate_hz=500.0), emg=SimpleNamespace(channels=16),
                    decoder=lambda w: w)
    with pytest.raises(ValueError, match="unknown links"):
        LoopConfig(timeouts=(("imu", 0.1),))
    with pytest.raises(ValueError, match=r"max_pressure_psi must be in \(0, 100\]"):
        safety.Limits(max_pressure_psi=1e39)  # before: accepted, and the send raised OverflowError
    with pytest.raises(ValueError, match="margin_deg"):
        safety.Limits(margin_deg=math.nan)  # before: accepted, and 40 psi passed at the joint limit


def test_rotate_moves_the_log_and_its_samples_together(tmp_path):
    path = tmp_path / "loop.jsonl"
    for session in range(3):
        log.rotate(path)
        lg = log.LoopLog(path)
        lg.write({"session": session})
        if session != 1:
            lg.samples(0, {"encoders": np.full((1, 5), session)})
        lg.close()
    prev = tmp_path / "loop.prev.jsonl"
    assert log.read(prev)[0] == {"session": 1} and log.read_samples(prev) == {}  # no older samples paired
    assert log.read(path)[0] == {"session": 2} and log.read_samples(path)["encoders"][1][0, 0] == 2

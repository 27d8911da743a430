"""The serial framing and the safety layer of the hardware bridge, with property-based tests (hypothesis)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import framing, safety

payloads = st.binary(max_size=40)


def test_crc_matches_the_standard_check_value():
    assert framing.crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE check value


def test_frame_roundtrip_and_limits():
    f = framing.encode(300, b"hello")
    assert f[0] == framing.START and f[1] == 5 and f[2] == 300 % 256 and len(f) == 3 + 5 + 2
    assert framing.Decoder().feed(f) == [framing.Frame(44, b"hello")]
    with pytest.raises(ValueError, match="exceeds"):
        framing.encode(0, bytes(256))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(payloads, st.binary(max_size=12)), min_size=1, max_size=12), st.integers(1, 17))
def test_decoder_recovers_every_frame_through_garbage_and_any_chunking(items, chunk):
    stream, sent = b"", []
    for i, (payload, junk) in enumerate(items):
        junk = junk.replace(bytes((framing.START,)), b"\x00")  # garbage without start bytes
        stream += junk + framing.encode(i, payload)
        sent.append(framing.Frame(i, payload))
    dec, got = framing.Decoder(), []
    for k in range(0, len(stream), chunk):
        got += dec.feed(stream[k:k + chunk])
    assert got == sent
    assert dec.stats.crc_errors == 0 and dec.stats.seq_gaps == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(payloads, min_size=3, max_size=10), st.data())
def test_corrupted_frames_are_dropped_and_counted(items, data):
    frames = [bytearray(framing.encode(i, p)) for i, p in enumerate(items)]
    bad = data.draw(st.integers(1, len(frames) - 2))
    pos = data.draw(st.integers(1, len(frames[bad]) - 1))
    frames[bad][pos] ^= data.draw(st.integers(1, 255))  # flip bits after the start byte
    flush = b"".join(framing.encode(100 + k, b"") for k in range(60))  # later traffic (a bad length waits for it)
    got = framing.Decoder().feed(b"".join(bytes(f) for f in frames) + flush)
    seqs = [f.seq for f in got if f.seq < 100]
    assert seqs == [i for i in range(len(items)) if i != bad]  # only the damaged frame is lost


def test_dropped_frames_show_as_sequence_gaps():
    dec = framing.Decoder()
    dec.feed(framing.encode(0, b"a") + framing.encode(3, b"b") + framing.encode(4, b"c"))
    assert dec.stats.seq_gaps == 2 and dec.stats.frames == 3


finite = st.floats(-1e6, 1e6, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True)
triples = st.lists(anything, min_size=3, max_size=3)


@settings(max_examples=500, deadline=None)
@given(triples, triples, triples)
def test_no_input_makes_the_safety_layer_emit_an_out_of_range_command(cmd, q, qd):
    lim = safety.Limits()
    out, _ = safety.clamp(cmd, q, qd, lim)
    assert out.shape == (3,) and np.isfinite(out).all()
    assert np.all(np.abs(out) <= lim.max_pressure_psi)


@settings(max_examples=300, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3), st.lists(st.floats(-90, 250), min_size=3, max_size=3),
       st.lists(st.floats(-400, 400), min_size=3, max_size=3))
def test_safety_never_pushes_past_a_joint_limit_or_speeds_up_a_fast_joint(cmd, q, qd):
    lim = safety.Limits()
    out, _ = safety.clamp(cmd, q, qd, lim)
    q, qd = np.asarray(q), np.asarray(qd)
    hi = np.asarray(lim.joint_hi_deg) - lim.margin_deg
    lo = np.asarray(lim.joint_lo_deg) + lim.margin_deg
    assert not np.any((q >= hi) & (out > 0)) and not np.any((q <= lo) & (out < 0))
    fast = np.abs(qd) > lim.max_velocity_dps
    assert not np.any(fast & (np.sign(out) == np.sign(qd)) & (out != 0))


def test_nan_sensor_commands_the_safe_state():
    out, why = safety.clamp([10.0, 5.0, -3.0], [30.0, np.nan, 20.0], [0.0, 0.0, 0.0])
    assert np.all(out == 0) and "non-finite" in why
    out, why = safety.clamp([10.0, 5.0], [30.0, 0.0, 20.0], [0.0, 0.0, 0.0])
    assert np.all(out == 0) and "wrong sizes" in why


def test_watchdog_names_the_silent_link():
    w = safety.Watchdog({"encoders": 0.05, "emg": 0.1}, now=0.0)
    w.kick("encoders", 0.08)
    assert w.expired(0.12) == ["emg"]
    assert w.expired(0.2) == ["encoders", "emg"]
    with pytest.raises(KeyError, match="unknown link"):
        w.kick("imu", 0.0)


class _FakeEncoders:
    def __init__(self):
        self.queue = []

    def receive(self):
        out, self.queue = self.queue, []
        return out


class _FakeActuator:
    """Acknowledges every command at once, as the board does."""

    def __init__(self):
        self.sent = []

    def send(self, payload, urgent=False):
        self.sent.append(payload)
        return len(self.sent) % 256

    def receive(self):
        return [framing.Frame(0, b"K" + bytes((len(self.sent) % 256,)))] if self.sent else []


class _FakeEMG:
    channels = 2

    def __init__(self):
        self.queue = np.zeros((0, 2), np.float32)

    def read(self):
        out, self.queue = self.queue, np.zeros((0, 2), np.float32)
        return out


counts = st.integers(-2**31, 2**31 - 1)
weird = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.lists(counts, min_size=3, max_size=3), st.integers(0, 2**32 - 1),
                          st.lists(weird, min_size=3, max_size=3), st.booleans()), min_size=1, max_size=25))
def test_no_sensor_or_decoder_sequence_makes_the_loop_send_an_out_of_range_command(tmp_path_factory, ticks):
    from bridge import boards, log
    from bridge.loop import ControlLoop, LoopConfig

    enc, act, emg = _FakeEncoders(), _FakeActuator(), _FakeEMG()
    decoded = iter([np.asarray(t[2], np.float64) for t in ticks] * 2)
    path = tmp_path_factory.mktemp("loop") / "log.jsonl"
    loop = ControlLoop(act, enc, log.LoopLog(path), LoopConfig(hop=1, window=4), emg=emg,
                       decoder=lambda w: next(decoded))
    for c, micros, _, with_emg in ticks:
        enc.queue = [framing.Frame(0, boards.encoder_payload(c, micros))]
        if with_emg:
            emg.queue = np.full((3, 2), np.float32(1.0))
        loop.step()
    lim = safety.Limits()
    for p in act.sent:
        kind, (psi,) = boards.parse(p)
        assert kind == "pressure" and np.isfinite(psi).all() and np.all(np.abs(psi) <= lim.max_pressure_psi)

"""The framed serial links against simulated boards over a pty pair: commands and acknowledgements, the
encoder stream, garbage, dropped frames, a stalled stream and unplugging."""

import time

import numpy as np
import pytest

from bridge import boards
from bridge.safety import Watchdog


def _until(cond, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.002)
    return False


def _drain(link, frames, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        frames += link.receive()
        time.sleep(0.002)
    return frames


def test_actuator_board_applies_and_acknowledges_pressure_commands():
    board = boards.SimulatedBoard("actuator")
    link = boards.BoardLink(board.port)
    seq = link.send(boards.pressure_payload([10.0, -5.0, 2.5]))
    frames = []
    assert _until(lambda: bool(frames.extend(link.receive()) or frames))
    assert boards.parse(frames[0].payload) == ("ack", (seq,))
    np.testing.assert_allclose(board.pressure, [10.0, -5.0, 2.5])
    link.close()
    board.unplug()


def test_encoder_stream_gives_angles_and_survives_garbage():
    angles = np.array([30.0, 10.0, 90.0])
    board = boards.SimulatedBoard("encoder", lambda: angles, rate_hz=500)
    link = boards.BoardLink(board.port)
    board.inject(b"\x13\x37 line noise \x00\xff")
    frames = _drain(link, [], 0.2)
    kind, (counts, _) = boards.parse(frames[-1].payload)
    assert kind == "encoders" and len(frames) > 20
    np.testing.assert_allclose(boards.counts_to_deg(counts), angles, atol=360 / boards.COUNTS_PER_REV)
    assert link.decoder.stats.skipped_bytes > 0 and link.decoder.stats.frames == len(frames)
    board.drop_next(3)
    _drain(link, frames, 0.1)
    assert link.decoder.stats.seq_gaps == 3  # the three lost frames are noticed
    link.close()
    board.unplug()


def test_stalled_stream_trips_the_watchdog():
    board = boards.SimulatedBoard("encoder", lambda: np.zeros(3), rate_hz=500)
    link = boards.BoardLink(board.port)
    dog = Watchdog({"encoders": 0.05}, time.monotonic())
    board.stall()
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        link.receive()  # anything still in flight
        if dog.expired(time.monotonic()):
            break
        time.sleep(0.005)
    assert dog.expired(time.monotonic()) == ["encoders"]
    board.stall(False)
    assert _until(lambda: bool(link.receive()))
    dog.kick("encoders", time.monotonic())
    assert dog.expired(time.monotonic()) == []
    link.close()
    board.unplug()


def test_unplugging_raises_link_lost():
    board = boards.SimulatedBoard("encoder", lambda: np.zeros(3))
    link = boards.BoardLink(board.port)
    assert _until(lambda: bool(link.receive()))
    board.unplug()
    with pytest.raises(boards.LinkLost, match="gone"):
        for _ in range(100):
            link.receive()
            link.send(boards.pressure_payload(np.zeros(3)))
            time.sleep(0.005)


def test_missing_port_says_what_to_check():
    with pytest.raises(boards.LinkLost, match="plugged in"):
        boards.BoardLink("/dev/does-not-exist")


def test_malformed_payloads_are_refused():
    with pytest.raises(ValueError, match="unknown"):
        boards.parse(b"Zabc")
    with pytest.raises(ValueError, match="wrong length"):
        boards.parse(b"P\x00\x01")

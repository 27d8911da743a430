"""Fault injection against the bridge's other links: the stimulator's bounds and silence timeout, the twist
publisher with a subscriber that stops reading or is cut mid-message, the Trigno client after stray bytes."""

import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import stim, trigno, twist


@pytest.mark.parametrize("kw", [{"pulse_us": 60000}, {"pulse_us": 0}, {"freq_hz": 0}, {"freq_hz": 1000}])
def test_stimulation_outside_the_devices_range_is_refused_on_both_sides(kw):
    cmd = stim.Command(1, True, **kw)
    with pytest.raises(ValueError, match="outside the device's range"):
        cmd.pack()
    good = bytearray(stim.Command(1, True).pack())
    raw = stim.struct.pack(stim.FORMAT, stim.MAGIC, 0, 1, 1, cmd.freq_hz, cmd.pulse_us, 0.0)
    with pytest.raises(ValueError, match="outside the device's range"):
        stim.Command.unpack(raw)  # a child node never acts on it
    assert stim.Command.unpack(bytes(good)).on
    if "pulse_us" in kw:
        with pytest.raises(ValueError, match="outside the device's range"):
            stim.Parent((1, 2), pulse_us=kw["pulse_us"])  # before any connection


def test_a_byte_trickle_does_not_keep_stimulation_on():
    node = stim.ChildNode(timeout_s=0.2)
    sock = socket.create_connection(("127.0.0.1", node.port))
    sock.sendall(stim.Command(1, True).pack())
    end = time.monotonic() + 2
    while not node.on and time.monotonic() < end:
        time.sleep(0.005)
    t_on = time.monotonic()
    while node.on and time.monotonic() - t_on < 1.5:
        sock.sendall(b"\x00")  # one byte every 20 ms, never a whole message
        time.sleep(0.02)
    off = time.monotonic() - t_on
    assert not node.on and off < 0.2 + 0.25, off  # before: on for as long as the trickle lasted (here 1.5 s); a
    # margin for a loaded host
    assert [why for _, why in node.log if isinstance(why, str)][:1] == ["timeout"]
    sock.close()
    node.close()


def test_the_publisher_never_blocks_on_a_subscriber_that_stops_reading():
    pub = twist.Publisher()
    stuck = socket.socket()  # connects and never reads; a small window, so it fills long before the live one's
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stuck.connect(("127.0.0.1", pub.port))
    live = twist.Subscriber(pub.port, timeout_s=30.0)
    pub.wait_for_subscribers(2)
    got = []
    reader = threading.Thread(target=lambda: [got.append(live.receive()) for _ in iter(lambda: pub.dropped, 1)],
                              daemon=True)
    reader.start()

    def publish_until_dropped():
        sent = 0
        while not pub.dropped and sent < 200000:
            pub.publish(0.1, 0.0)
            sent += 1
            if sent % 100 == 0:
                time.sleep(0.001)  # let the live subscriber keep up

    # before: publish blocked forever in sendall once the stuck subscriber's window was full. Judged by whether the
    # publishing ends at all, not by how long a publish took: a loaded host can pause any thread for seconds
    publisher = threading.Thread(target=publish_until_dropped, daemon=True)
    publisher.start()
    publisher.join(60)
    assert not publisher.is_alive(), "publish blocked on the subscriber that stopped reading"
    assert pub.dropped == 1 and pub.n_subscribers == 1  # the stuck one is dropped, the live one kept
    pub.publish(0.0, 0.0)
    reader.join(5)
    assert got and [m.seq for m in got] == list(range(len(got)))
    stuck.close()
    live.close()
    pub.close()


def test_a_subscriber_timed_out_mid_message_resynchronises():
    server = socket.create_server(("127.0.0.1", 0))
    sub = twist.Subscriber(server.getsockname()[1], timeout_s=0.1)
    conn, _ = server.accept()
    msgs = [twist.Twist(0.5, -0.2, seq=i).pack() for i in range(3)]
    conn.sendall(msgs[0][:20])  # the publisher stalls mid-message
    with pytest.raises(TimeoutError, match="20 bytes of one kept"):
        sub.receive()
    conn.sendall(msgs[0][20:] + b"\x01\x02junk" + msgs[1])
    assert sub.receive().seq == 0 and sub.receive().seq == 1  # before: every later message shifted
    assert sub.skipped_bytes == 6
    conn.sendall(msgs[2][:5])

    def trickle():  # one byte every 20 ms while the subscriber waits: 0.5 s, and never a whole message
        for b in msgs[2][5:30]:
            time.sleep(0.02)
            conn.sendall(bytes([b]))

    sender = threading.Thread(target=trickle, daemon=True)
    t0 = time.monotonic()
    sender.start()
    with pytest.raises(TimeoutError):  # the timeout covers the whole message (before: each byte restarted it)
        sub.receive()
    assert time.monotonic() - t0 < 0.1 + 0.25  # the 0.1 s timeout, a margin for a loaded host; the trickle: 0.5 s
    sender.join(5)
    for s in (conn, server):
        s.close()
    sub.close()


@settings(max_examples=30, deadline=None, derandomize=True)  # a shifted frame of c channels looks plausible with
@given(st.integers(1, 3), st.integers(12, 32), st.integers(0, 2**32 - 1))  # probability ≈ 0.55**c: fixed examples
def test_trigno_client_resynchronises_after_stray_bytes_and_counts_them(n_stray, channels, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.02, (40, channels)).astype("<f4")  # EMG-like values (volts)
    server = socket.create_server(("127.0.0.1", 0))
    client = trigno.StreamClient("127.0.0.1", server.getsockname()[1], channels)
    conn, _ = server.accept()
    conn.sendall(x[:10].tobytes() + bytes(rng.integers(0, 256, n_stray, dtype=np.uint8)) + x[10:].tobytes())
    got, end = [], time.monotonic() + 2
    while sum(map(len, got)) < 40 and time.monotonic() < end:
        got.append(client.read())
        time.sleep(0.002)
    np.testing.assert_array_equal(np.concatenate(got), x)  # before: every frame after the stray bytes shifted
    assert client.bad_frames == 1 and client.skipped_bytes == n_stray  # before: bad_frames stayed 0
    for s in (conn, server):
        s.close()
    client.close()

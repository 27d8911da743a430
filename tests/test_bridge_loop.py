"""The host control loop against simulated boards (pty) and a simulated Trigno stream (TCP): it tracks a
reference, goes to zero pressure when a link stalls or the decoder is late, stops safely when a board is
unplugged, and its log survives a SIGKILL with every command it sent up to the log's flush interval."""

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from bridge import boards, framing, log, trigno
from bridge.loop import ControlLoop, LoopConfig


class Plant:
    """Joints that move at 10 deg/s per psi (a stand-in for the arm; the loop only sees its encoders)."""

    def __init__(self, board: boards.SimulatedBoard):
        self.q = np.zeros(3)
        self.board, self.alive = board, True
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        last = time.monotonic()
        while self.alive:
            time.sleep(0.002)
            now = time.monotonic()  # integrate over the time that passed: a loaded CPU oversleeps
            self.q = self.q + 10.0 * self.board.pressure * (now - last)
            last = now


@pytest.fixture
def rig(tmp_path):
    act = boards.SimulatedBoard("actuator")
    plant = Plant(act)
    enc = boards.SimulatedBoard("encoder", lambda: plant.q, rate_hz=500)
    links = boards.BoardLink(act.port), boards.BoardLink(enc.port)
    yield act, enc, plant, links, log.LoopLog(tmp_path / "loop.jsonl"), tmp_path / "loop.jsonl"
    plant.alive = False
    for link in links:
        link.close()
    for b in (act, enc):
        try:
            b.unplug()
        except OSError:
            pass


def test_loop_tracks_a_reference_and_logs_every_tick(rig):
    act, enc, plant, (a, e), lg, path = rig
    loop = ControlLoop(a, e, lg, reference_deg=np.array([30.0, 20.0, 60.0]))
    assert loop.run(1.0) == "done"
    lg.close()
    ref = np.array([30.0, 20.0, 60.0])
    assert np.all(np.abs(plant.q - ref) < 0.15 * ref), plant.q  # from 0: most of the way there in 1 s
    records = [r for r in log.read(path) if "cmd" in r]
    assert log.read(path)[-1] == log.CLOSED
    assert len(records) == loop.ticks > 50
    assert all(np.all(np.abs(r["cmd"]) <= 40.0) for r in records)
    no_reading = [r for r in records if not np.all(np.isfinite(np.asarray(r["q"], float)))]  # any before the first
    assert all(r["safety"] == "non-finite command or sensor value" and not np.any(r["cmd"]) for r in no_reading)


def test_before_any_encoder_reading_the_loop_commands_zero(rig):
    act, enc, plant, (a, e), lg, path = rig
    enc.stall()
    time.sleep(0.05)
    while e.receive():  # drain what the encoder sent before it stalled
        time.sleep(0.01)
    r = ControlLoop(a, e, lg, reference_deg=np.array([30.0, 20.0, 60.0])).step()
    assert r["safety"] == "non-finite command or sensor value" and not np.any(r["cmd"])


def test_stalled_encoders_command_zero_pressure(rig):
    act, enc, plant, (a, e), lg, path = rig
    loop = ControlLoop(a, e, lg, reference_deg=np.array([60.0, 0.0, 0.0]))
    loop.run(0.2)
    lg.flush()
    assert any(np.any(np.asarray(r["cmd"]) != 0) for r in log.read(path))
    enc.stall()
    loop.run(0.3)
    lg.flush()
    end = time.monotonic() + 1.0  # the board's thread applies the last command when it next runs
    while np.any(act.pressure) and time.monotonic() < end:
        time.sleep(0.005)
    assert np.all(act.pressure == 0)
    assert log.read(path)[-1]["safety"] == "silent: encoders"


def test_unplugged_actuator_stops_the_loop_and_says_so(rig):
    act, enc, plant, (a, e), lg, path = rig
    loop = ControlLoop(a, e, lg, reference_deg=np.array([30.0, 0.0, 0.0]))
    loop.run(0.1)
    act.unplug()
    reason = loop.run(1.0)
    assert reason.startswith("stopped") and "gone" in reason
    lg.flush()
    assert "stopped" in log.read(path)[-1]["event"]


def test_emg_decoder_sets_the_reference_and_a_late_decoder_is_overridden(rig):
    act, enc, plant, (a, e), lg, path = rig
    base = trigno.SimulatedBase(lambda n: np.full((n, 16), 0.5, np.float32))
    emg = trigno.StreamClient("127.0.0.1", base.port)
    cfg = LoopConfig(window=48, emg_channels=(0, 1, 2, 3))
    loop = ControlLoop(a, e, lg, cfg, emg=emg, decoder=lambda w: np.array([40.0 * w.mean(), 0.0, 0.0]))
    loop.run(0.3)
    np.testing.assert_allclose(loop.q_ref, [20.0, 0.0, 0.0])
    slow = ControlLoop(a, e, lg, cfg, emg=emg, decoder=lambda w: time.sleep(0.02) or np.zeros(3))
    slow.run(0.3)
    lg.flush()
    assert any(r.get("safety") == "decoder late" for r in log.read(path))
    emg.close()
    base.close()


def test_features_see_every_stream_and_a_silent_imu_stream_zeroes_the_command(rig):
    act, enc, plant, (a, e), lg, path = rig
    emg_base = trigno.SimulatedBase(lambda n: np.full((n, 16), 0.5, np.float32))
    aux_base = trigno.SimulatedBase(lambda n: np.full((n, 9), 3.0, np.float32), 9, trigno.AUX_HZ)
    emg = trigno.StreamClient("127.0.0.1", emg_base.port)
    aux = trigno.StreamClient("127.0.0.1", aux_base.port, 9)
    seen = []

    def features(e, x, q):  # newest samples last; the decoder gets what this returns
        seen.append((e.shape, x.shape, q.shape, float(x[-1, 0]), float(e[-1, 0])))
        return np.concatenate([e[-10:, :2], x[-10:, :2]], axis=1)

    cfg = LoopConfig(window=48, emg_buffer=200, aux_buffer=30, encoder_buffer=40, emg_channels=(0, 1, 2, 3))
    loop = ControlLoop(a, e, lg, cfg, emg=emg, aux=aux, features=features,
                       decoder=lambda w: np.array([w[:, 2:].mean() * 10.0, w[:, :2].mean(), 0.0]))
    loop.run(0.4)
    lg.flush()
    assert seen and seen[-1][:3] == ((200, 4), (30, 9), (40, 3)) and seen[-1][3:] == (3.0, 0.5)
    np.testing.assert_allclose(loop.q_ref, [30.0, 0.5, 0.0])
    records = [r for r in log.read(path) if "cmd" in r]
    assert all(r["emg_n"] >= 0 for r in records) and sum(r["emg_n"] for r in records) > 0.3 * 1925
    assert any(r["emg_n"] and abs(r["emg_ms"] - 0.25) < 1e-6 for r in records)  # mean square of 0.5 mV
    aux_base.stall()
    loop.run(0.3)
    lg.flush()
    last = log.read(path)[-1]
    # the stalled AUX stream is named (on a loaded machine the simulated encoder board may fall silent too)
    assert "aux" in last["safety"].removeprefix("silent: ").split(", ") and last["cmd"] == [0.0, 0.0, 0.0]
    lg.close()
    # every raw sample is in the log beside the records: all the frames the clients took in, per tick
    raw = log.read_samples(path)
    records = [r for r in log.read(path) if "cmd" in r]
    assert raw["emg"][1].shape == (emg.frames, 16) and np.all(raw["emg"][1] == 0.5)
    assert raw["aux"][1].shape == (aux.frames, 9) and np.all(raw["aux"][1] == 3.0)
    assert sum(r["emg_n"] for r in records) == emg.frames
    enc_ticks, enc_rows = raw["encoders"]
    assert len(enc_rows) == e.decoder.stats.frames and enc_rows.shape[1] == 5
    micros = enc_rows[:, 3].astype(np.int64) * 65536 + enc_rows[:, 4].astype(np.int64)
    assert np.all(np.diff(micros) > 0) and np.all(np.diff(enc_ticks) >= 0)
    size = log.samples_path(path).stat().st_size
    with open(log.samples_path(path), "r+b") as f:  # a crash mid-write: the cut block is skipped
        f.truncate(size - 7)
    assert 0 < len(log.read_samples(path)["emg"][1]) <= emg.frames
    for c in (emg, aux, emg_base, aux_base):
        c.close()


class _Replay:
    """A board link or Trigno client that hands the loop prepared input, one list entry per tick."""

    def __init__(self, per_tick, channels=0):
        self.per_tick, self.channels, self.port = list(per_tick), channels, "replay"

    def receive(self):  # a board link's frames
        return self.per_tick.pop(0) if self.per_tick else []

    def read(self):  # a stream client's samples
        return self.per_tick.pop(0) if self.per_tick else np.zeros((0, self.channels), np.float32)

    def send(self, payload, urgent=False):
        return 0


def test_a_streaming_extractor_gets_every_imu_and_encoder_sample_also_in_ticks_without_emg(tmp_path):
    """The EMG arrives over TCP in bursts, so some ticks bring encoder and IMU frames but no EMG. The loop pushed
    into the streaming extractor only in ticks with EMG: the other ticks' frames were lost (14 % of the encoder
    frames in a loaded simulated session), the held encoder ran ahead of its samples and was clipped to the newest
    one, and on that session's streams the decoder's prior (constant acceleration through 128 samples) missed the
    angle 80 ms ahead by 5.3° instead of 2.9°. Here EMG comes every other tick, the slower streams every tick:
    every window equals the offline pipeline's."""
    from tasks import myo, myo_online
    from tasks import signals as S

    rng = np.random.default_rng(0)
    seconds, tick_s = 1.2, 0.01
    emg = rng.normal(size=(int(seconds * S.EMG_HZ), trigno.EMG_CHANNELS)).astype(np.float32)
    gyro = np.cumsum(rng.normal(size=(int(seconds * S.IMU_HZ), 9)), 0).astype(np.float32)
    counts = boards.deg_to_counts(np.cumsum(rng.normal(size=(int(seconds * S.ENCODER_HZ), 3)), 0))
    enc = np.deg2rad(boards.counts_to_deg(counts))  # what the encoder board's counts read
    fused, _ = myo.process_repetition(emg[:, :9], gyro, enc)
    n_ticks = int(seconds / tick_s) - 1
    upto = lambda k, fs: int((k + 1) * tick_s * fs)  # noqa: E731  samples of a stream at fs by the end of tick k
    emg_in = [emg[upto(k - 2, S.EMG_HZ) if k else 0: upto(k, S.EMG_HZ)] if k % 2 == 0 else emg[:0]
              for k in range(n_ticks)]  # in bursts: every other tick, two ticks' worth
    ahead = lambda k, fs: upto(k, fs) + 1  # noqa: E731  the IMU and encoders: never behind the EMG
    gyro_in = [gyro[ahead(k - 1, S.IMU_HZ) if k else 0: ahead(k, S.IMU_HZ)] for k in range(n_ticks)]
    enc_in = [[framing.Frame(j % 256, boards.encoder_payload(counts[j], 2000 * j))
               for j in range(ahead(k - 1, S.ENCODER_HZ) if k else 0, ahead(k, S.ENCODER_HZ))] for k in range(n_ticks)]
    features = myo_online.OnlineFeatures(gyro_columns=None)
    loop = ControlLoop(_Replay([]), _Replay(enc_in), log.LoopLog(tmp_path / "loop.jsonl"),
                       LoopConfig(emg_channels=tuple(range(9)), max_unacked=10**6),
                       emg=_Replay(emg_in, trigno.EMG_CHANNELS), aux=_Replay(gyro_in, 9), features=features)
    windows = 0
    for k in range(n_ticks):
        loop.step()
        i1 = upto(k, S.EMG_HZ) if k % 2 == 0 else upto(k - 1, S.EMG_HZ)  # EMG samples delivered so far
        if i1 >= 481:
            np.testing.assert_allclose(loop._window, fused[i1 - 481: i1], rtol=1e-5, atol=1e-6)
            windows += 1
    assert windows > 50 and features.n == upto((n_ticks - 1) // 2 * 2, S.EMG_HZ)  # every EMG sample too
    loop.log.close()


def test_decoder_window_mismatch_is_refused(rig):
    act, enc, plant, (a, e), lg, path = rig
    base = trigno.SimulatedBase(lambda n: np.zeros((n, 16), np.float32))
    emg = trigno.StreamClient("127.0.0.1", base.port)

    class Dec:
        input_shape = (25, 10)

        def __call__(self, w):
            return np.zeros(3)

    with pytest.raises(ValueError, match=r"expects windows of shape \(25, 10\)"):
        ControlLoop(a, e, lg, LoopConfig(window=481), emg=emg, decoder=Dec())
    with pytest.raises(ValueError, match=r"the EMG stream does not have \(it sends 16 per frame\)"):
        ControlLoop(a, e, lg, LoopConfig(window=25, emg_channels=(0, 16)), emg=emg, decoder=Dec())
    emg.close()
    base.close()


def test_trigno_client_reads_whole_frames_and_reports_loss():
    base = trigno.SimulatedBase(lambda n: np.arange(n * 16, dtype=np.float32).reshape(n, 16) % 7)
    client = trigno.StreamClient("127.0.0.1", base.port)
    got = []
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        got.append(client.read())
        time.sleep(0.005)
    x = np.concatenate(got)
    assert x.shape[1] == 16 and 400 < len(x) < 800  # ~1926 frames/s for 0.3 s
    base.close()
    with pytest.raises(trigno.StreamLost):
        for _ in range(200):
            client.read()
            time.sleep(0.005)
    with pytest.raises(trigno.StreamLost, match="base station"):
        trigno.StreamClient("127.0.0.1", 1)


LOADED_S = 0.25  # how late a thread of a process on a loaded 2-core host may run


def test_killed_loop_loses_no_command_older_than_the_flush_interval_and_the_restart_goes_on(tmp_path):
    act = boards.SimulatedBoard("actuator")
    enc = boards.SimulatedBoard("encoder", lambda: np.array([10.0, 5.0, 20.0]), rate_hz=500)
    path = tmp_path / "loop.jsonl"
    script = textwrap.dedent(f"""
        import numpy as np
        from bridge import boards, log
        from bridge.loop import ControlLoop
        loop = ControlLoop(boards.BoardLink({act.port!r}), boards.BoardLink({enc.port!r}),
                           log.LoopLog({str(path)!r}), reference_deg=np.array([30.0, 0.0, 0.0]))
        print("ready", flush=True)
        loop.run(30.0)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    killed = time.monotonic()
    proc.wait()
    time.sleep(0.05)
    commands = [f for f in act.received if f.payload[:1] == b"P"]
    records = [r for r in log.read(path) if "cmd" in r]
    assert len(commands) > 10
    # the unflushed tail: the commands of one flush interval (plus the tick in flight) and of the flusher's own
    # delay, its write and fsync and its thread's wake-up: milliseconds on an idle host, LOADED_S at worst on a
    # loaded 2-core one (seen: 80 ms); a log flushed only at close would lose all 50
    assert len(records) >= len(commands) - ((log.FLUSH_INTERVAL_S + LOADED_S) * 100 + 2)
    assert records[-1]["t"] > killed - log.FLUSH_INTERVAL_S - LOADED_S
    n = min(len(records), len(commands))
    logged = [np.asarray(r["cmd"], np.float32) for r in records[:n]]
    sent = [boards.parse(f.payload)[1][0] for f in commands[:n]]
    np.testing.assert_allclose(np.array(sent), np.array(logged), atol=1e-5)
    with open(path, "ab") as f:  # as if the kill had cut a line short
        f.write(b'{"t": 1.0, "tick"')
    with open(log.samples_path(path), "ab") as f:
        f.write(b"\x07\x00")
    lg = log.LoopLog(path)  # the restart cuts the partial tails and says so
    lg.write({"tick": 0, "cmd": [0.0, 0.0, 0.0]})
    lg.samples(0, {"encoders": np.ones((2, 5))})
    lg.close()
    reopened = [r for r in log.read(path) if r.get("event") == "reopened"]
    assert reopened == [{**reopened[0], "cut_bytes": 17, "cut_sample_bytes": 2, "previous_closed": False}]
    assert log.read(path)[-2] == {"tick": 0, "cmd": [0.0, 0.0, 0.0]}
    assert len(log.read_samples(path)["encoders"][1]) == len(log.read_samples(path)["encoders"][0])
    for b in (act, enc):
        b.unplug()

"""The hardware bridge's costs: exported-decoder latency, the control loop over a pty link, and the framing.

1. Exported decoder: the attention CNN-LSTM (untrained parameters; the cost does not depend on their values)
   exported with `learners.export.save` and loaded with `load`, one (481, 21) window per call (250 ms of
   EMG + IMU features) — the study required < 10 ms; the aim is < 1 ms. Then the same with the window's
   features computed by one fresh causal pass over 1 s of raw streams first, and with the
   streaming features (`tasks.myo_online.OnlineFeatures`) taking one new 16 ms chunk, as the online loop does.
2. Control loop: `bridge.loop.ControlLoop` against simulated actuator and encoder boards on pty pairs at
   the encoders' 500 Hz, EMG-free; the time one tick takes (read, control, safety, fsync'ed log, send) and
   the jitter of the tick period; plus the command → acknowledgement round trip over the pty.
3. Framing: frames per second `bridge.framing` encodes + decodes in Python, against the wire limit at
   115200 baud 8N1 (10 bits per byte) for the 18-byte pressure frame and the 21-byte encoder frame.

    taskset -c 0 python benchmarks/bridge_latency.py
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import jax
import numpy as np

from bridge import boards, framing, log
from bridge.loop import ControlLoop, LoopConfig
from learners import export
from learners.networks.decoders import make_controller_fn, make_decoder
from tasks import myo_online
from tasks import signals as S


def _ms(x) -> str:
    x = 1e3 * np.asarray(x)
    return f"p50 {np.median(x):.3f} ms, p99 {np.percentile(x, 99):.3f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decoder", default="attention_cnn_lstm")
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--loop-s", type=float, default=3.0)
    args = ap.parse_args()
    tmp = pathlib.Path(tempfile.mkdtemp())

    dec = make_decoder(args.decoder, horizon=5, out_dim=3)
    window = np.zeros((481, 21), np.float32)
    params = dec.init(jax.random.PRNGKey(0), window)
    export.save(tmp / "decoder", make_controller_fn(dec)(params), window, {"network": dec.describe()})
    f = export.load(tmp / "decoder")
    f(window)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        f(window)
        times.append(time.perf_counter() - t0)
    print(f"exported {args.decoder} decoder, one (481, 21) window: {_ms(times)} (study limit 10 ms)")
    rng = np.random.default_rng(0)
    emg, gyro, enc_deg = rng.normal(0, 0.05, (1925, 9)), rng.normal(0, 30, (150, 9)), rng.normal(30, 5, (500, 3))
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        f(S.causal_features(emg, gyro, np.deg2rad(enc_deg))[-481:])
        times.append(time.perf_counter() - t0)
    print(f"window features by one causal pass over 1 s of raw streams + the decoder: {_ms(times)}")
    online = myo_online.OnlineFeatures()
    chunk = (rng.normal(0, 0.05, (30, 9)), rng.normal(0, 30, (3, 9)), rng.normal(30, 5, (8, 3)))
    while online.push(*chunk) is None:  # fill the window
        pass
    feat, both = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        w = online.push(*chunk)
        t1 = time.perf_counter()
        f(w)
        both.append(time.perf_counter() - t0)
        feat.append(t1 - t0)
    print(f"streaming features of one new 16 ms chunk (30 EMG, 3 IMU, 8 encoder samples; the offline pipeline's "
          f"filters with their state): {_ms(feat)}; + the decoder: {_ms(both)}; ratio to the 1 s recompute "
          f"{np.median(both) / np.median(times):.2f}")

    act = boards.SimulatedBoard("actuator")
    enc = boards.SimulatedBoard("encoder", lambda: np.array([10.0, 5.0, 20.0]), rate_hz=500)
    a, e = boards.BoardLink(act.port), boards.BoardLink(enc.port)
    rtt = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        seq = a.send(boards.pressure_payload(np.zeros(3)))
        while not any(boards.parse(fr.payload) == ("ack", (seq,)) for fr in a.receive()):
            pass
        rtt.append(time.perf_counter() - t0)
    print(f"command → acknowledgement over the pty: {_ms(rtt)}")
    loop = ControlLoop(a, e, log.LoopLog(tmp / "loop.jsonl"), LoopConfig(rate_hz=500.0),
                       reference_deg=np.array([20.0, 5.0, 30.0]))
    ticks, stamps = [], []
    end = time.monotonic() + args.loop_s
    next_t = time.monotonic()
    while time.monotonic() < end:
        t0 = time.perf_counter()
        loop.step()
        ticks.append(time.perf_counter() - t0)
        stamps.append(time.monotonic())
        next_t += 1 / 500.0
        time.sleep(max(0.0, next_t - time.monotonic()))
    period = np.diff(stamps)
    print(f"control loop at 500 Hz over {args.loop_s:g} s: {len(ticks)} ticks, tick {_ms(ticks)}; period "
          f"mean {1e3 * period.mean():.3f} ms, jitter (SD) {1e3 * period.std():.3f} ms, "
          f"max {1e3 * period.max():.3f} ms")
    for b in (act, enc):
        b.unplug()

    payload = boards.pressure_payload(np.ones(3))
    n = 20000
    t0 = time.perf_counter()
    dec_ = framing.Decoder()
    for i in range(n):
        dec_.feed(framing.encode(i, payload))
    fps = n / (time.perf_counter() - t0)
    for name, size in (("pressure", len(framing.encode(0, payload))),
                       ("encoder", len(framing.encode(0, boards.encoder_payload([0, 0, 0], 0))))):
        print(f"{name} frame {size} bytes: wire limit at 115200 baud {115200 / 10 / size:,.0f} frames/s")
    print(f"framing encode + decode in Python: {fps:,.0f} frames/s ({fps / (11520 / 18):.0f}× the wire limit)")


if __name__ == "__main__":
    main()

"""End-to-end BCI latency: from a window's last sample to its twist arriving in the robot process.

Per decision: the window (C, W) µV is taken as complete at t0 (`time.monotonic`, one clock for every process
on Linux) → band-pass + notch (causal, `sosfilt`, or zero-phase) → standardise → the decoder's jitted forward
pass → class → the command's first `cmd_vel` set-point → `bridge.twist.Publisher.publish` over TCP on
127.0.0.1 → received by `Subscriber.receive` in a separate robot process, which stamps the arrival. One
decision every `--period-ms`, so no message queues behind another. Decoders carry untrained parameters (the
cost does not depend on their values); windows are real EEGMMIDB trials with `--data`, else noise.
Acquisition (amplifier → host) is not included. The study reports ≈ 200 ms processing after its 6 s window.

    taskset -c 0 python benchmarks/bci_e2e_latency.py --data ../shared/data/eegmmidb   # one CPU core
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np


def _robot(port: int, n: int, conn) -> None:
    """The robot process: receive n twists, send back their (seq, arrival time)."""
    from bridge.twist import Subscriber

    sub = Subscriber(port, timeout_s=60.0)
    conn.send("ready")
    conn.send([(m.seq, time.monotonic()) for m in (sub.receive() for _ in range(n))])
    sub.close()


def main() -> None:
    import jax
    import jax.numpy as jnp

    from bridge.twist import Publisher
    from learners.networks.eeg_decoders import NAMES, make_decoder
    from tasks import bci_drive as BD
    from tasks import eeg_preprocess as PP
    from tasks import eegmmidb as EMI
    from tasks.eeg import adjacency

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="an EEGMMIDB folder: real 4 s windows at 160 Hz (default: noise)")
    p.add_argument("--decoders", default=",".join(NAMES))
    p.add_argument("--windows", type=int, default=200, help="decisions per decoder (default: %(default)s)")
    p.add_argument("--period-ms", type=float, default=50.0, help="time between decisions (default: %(default)s)")
    p.add_argument("--zero-phase", action="store_true", help="filter with sosfiltfilt instead of causally")
    a = p.parse_args()
    if a.data:
        x = EMI.load(a.data, EMI.subject_ids(a.data)[:1]).x
    else:
        x = np.random.default_rng(0).normal(0, 20, (90, 22, 640)).astype(np.float32)
    fs, line = EMI.FS_HZ, EMI.LINE_HZ
    mean, std = np.zeros(x.shape[1], np.float32), np.full(x.shape[1], 20.0, np.float32)
    names = a.decoders.split(",")
    first_twist = [BD.twists(c, 0.05)[0] for c in range(len(BD.COMMANDS))]  # the diffdrive's 20 Hz control period
    print(f"backend {jax.default_backend()}, {len(os.sched_getaffinity(0))} CPU core(s), windows {x.shape[1:]} at "
          f"{fs:g} Hz, {'zero-phase' if a.zero_phase else 'causal'} filtering, one decision per {a.period_ms:g} ms")
    pub = Publisher()
    parent, child = mp.get_context("spawn").Pipe()
    robot = mp.get_context("spawn").Process(target=_robot, args=(pub.port, a.windows * len(names), child))
    robot.start()
    assert parent.recv() == "ready"
    pub.wait_for_subscribers(1, timeout_s=60.0)
    sent, decide = [], []
    for name in names:
        model = make_decoder(name, adjacency=adjacency())
        v = model.init(jax.random.PRNGKey(0), jnp.zeros((1, *x.shape[1:])), train=False)
        fwd = jax.jit(lambda v, z: model.apply(v, z, train=False)[0].argmax())  # noqa: B023
        int(fwd(v, jnp.zeros((1, *x.shape[1:]))))  # compile before timing
        for i in range(a.windows):
            window = x[i % len(x)]
            t0 = time.monotonic()
            z = PP.filter_trials(window, fs=fs, notch=line, causal=not a.zero_phase)
            z = (z - mean[:, None]) / std[:, None]  # a fold's training statistics (values do not change the cost)
            c = int(fwd(v, jnp.asarray(z[None])))
            t1 = time.monotonic()
            msg = pub.publish(*first_twist[c])
            sent.append((name, msg.seq, t0))
            decide.append(t1 - t0)
            time.sleep(max(0.0, a.period_ms / 1e3 - (time.monotonic() - t0)))
    arrivals = dict(parent.recv())
    robot.join(timeout=30)
    pub.close()
    print("| decoder | decide p50 (ms) | end to end p50 (ms) | end to end p99 (ms) | max (ms) | n |")
    print("|---|---|---|---|---|---|")
    for name in names:
        e2e = 1e3 * np.array([arrivals[s] - t0 for n, s, t0 in sent if n == name])
        dec = 1e3 * np.array([d for (n, _, _), d in zip(sent, decide, strict=True) if n == name])
        print(f"| {name} | {np.median(dec):.2f} | {np.median(e2e):.2f} | {np.percentile(e2e, 99):.2f} | "
              f"{e2e.max():.2f} | {e2e.size} |")


if __name__ == "__main__":
    main()

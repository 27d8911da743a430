"""Time and size of generating the simulated myoelectric dataset, and the personalisation gap.

    python benchmarks/myo_dataset.py              # the study's full scale
    python benchmarks/myo_dataset.py --small      # the CI config
    python benchmarks/myo_dataset.py --emg torque    # EMG from joint torques (default: the MyoSuite/MoBL arms)

Prints generation wall time, the TaskSet's size in memory, peak RSS, the time
a fresh process takes to load it from `tasks.myo_cache` instead (a temporary
cache folder: writing it, then a new Python importing exolab and loading it), and the
gap the attention CNN-LSTM trained on six users shows between unseen
repetitions of those users and two unseen users (a ratio near 1 would mean the
simulated users are too alike).
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

sys.path.insert(0, "tests")
from myo_gap import personalisation_gap  # noqa: E402

from tasks import myo, myo_cache  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="the small config used by the tests")
    p.add_argument("--seeds", type=int, default=3, help="user splits for the personalisation gap")
    p.add_argument("--emg", default=myo.MyoConfig.emg_source, choices=myo.EMG_SOURCES,
                   help=f"MyoConfig.emg_source (default: {myo.MyoConfig.emg_source})")
    p.add_argument("--passive", default=myo.MyoConfig.passive_curve, choices=myo.PASSIVE_CURVES,
                   help=f"MyoConfig.passive_curve, musculo EMG (default: {myo.MyoConfig.passive_curve})")
    args = p.parse_args()
    cfg = myo.small_config() if args.small else myo.default_config()
    cfg = dataclasses.replace(cfg, emg_source=args.emg, passive_curve=args.passive)
    t0 = time.perf_counter()
    ds = myo.make_dataset(cfg, jax.random.PRNGKey(0))
    wall = time.perf_counter() - t0
    nbytes = sum(np.asarray(x).nbytes for x in (ds.tasks.signals, ds.tasks.targets, ds.tasks.lengths))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(f"config: {'small' if args.small else 'full'} | {ds.tasks.n_tasks} tasks × {ds.tasks.n_shots} shots, "
          f"padded length {ds.tasks.signals.shape[2]} samples ({ds.tasks.signals.shape[2] / 1925.125:.2f} s)")
    print(f"generation: {wall:.1f} s | TaskSet {nbytes / 1e6:.0f} MB | peak RSS {rss:.2f} GiB")
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        myo_cache.dataset(cfg, jax.random.PRNGKey(0), cache_dir=cache, log=lambda s: None)  # simulates, writes
        write = time.perf_counter() - t0
        load = ("import time; t0 = time.perf_counter(); import jax; from tasks import myo, myo_cache\n"
                "import dataclasses\n"
                f"cfg = dataclasses.replace(myo.{'small' if args.small else 'default'}_config(), "
                f"emg_source={args.emg!r}, passive_curve={args.passive!r})\n"
                f"t = time.perf_counter(); ds = myo_cache.dataset(cfg, jax.random.PRNGKey(0), cache_dir={cache!r}, "
                "log=print)\n"
                "ds.tasks.signals.block_until_ready(); print(t - t0, time.perf_counter() - t)")
        out = subprocess.run([sys.executable, "-c", load], capture_output=True, text=True, check=True).stdout
        assert "loaded from the cache" in out, out
        imports, loading = (float(x) for x in out.split()[-2:])
        print(f"cache: simulate + write {write:.1f} s (this process, rollouts compiled) | a fresh process loads it "
              f"in {loading:.1f} s after {imports:.1f} s of imports, against {wall:.1f} s to simulate")
    print(f"{'split seed':>10s} {'MSE unseen reps':>16s} {'MSE unseen users':>17s} {'ratio':>6s}")
    for seed in range(args.seeds):
        a, b = personalisation_gap(ds, seed=seed)
        print(f"{seed:10d} {a:16.5f} {b:17.5f} {b / a:6.2f}", flush=True)


if __name__ == "__main__":
    main()

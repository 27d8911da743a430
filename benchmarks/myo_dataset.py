"""Time and size of generating the simulated myoelectric dataset, and the personalisation gap.

    python benchmarks/myo_dataset.py              # the study's full scale
    python benchmarks/myo_dataset.py --small      # the CI config

Prints generation wall time, the TaskSet's size in memory, peak RSS, and the
gap the attention CNN-LSTM trained on six users shows between unseen
repetitions of those users and two unseen users (a ratio near 1 would mean the
simulated users are too alike).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import jax
import numpy as np

sys.path.insert(0, "tests")
from myo_gap import personalisation_gap  # noqa: E402

from tasks import myo  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="the small config used by the tests")
    p.add_argument("--seeds", type=int, default=3, help="user splits for the personalisation gap")
    args = p.parse_args()
    cfg = myo.small_config() if args.small else myo.default_config()
    t0 = time.perf_counter()
    ds = myo.make_dataset(cfg, jax.random.PRNGKey(0))
    wall = time.perf_counter() - t0
    nbytes = sum(np.asarray(x).nbytes for x in (ds.tasks.signals, ds.tasks.targets, ds.tasks.lengths))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(f"config: {'small' if args.small else 'full'} | {ds.tasks.n_tasks} tasks × {ds.tasks.n_shots} shots, "
          f"padded length {ds.tasks.signals.shape[2]} samples ({ds.tasks.signals.shape[2] / 1925.125:.2f} s)")
    print(f"generation: {wall:.1f} s | TaskSet {nbytes / 1e6:.0f} MB | peak RSS {rss:.2f} GiB")
    print(f"{'split seed':>10s} {'MSE unseen reps':>16s} {'MSE unseen users':>17s} {'ratio':>6s}")
    for seed in range(args.seeds):
        a, b = personalisation_gap(ds, seed=seed)
        print(f"{seed:10d} {a:16.5f} {b:17.5f} {b / a:6.2f}", flush=True)


if __name__ == "__main__":
    main()

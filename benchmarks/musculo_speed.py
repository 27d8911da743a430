"""Time to generate one 20 s repetition for one user from the reduced MyoSuite/MoBL arm (tasks/musculo.py).

    python benchmarks/musculo_speed.py                  # feedback (computed muscle control), native MuJoCo
    python benchmarks/musculo_speed.py --open-loop      # static optimisation on the reference, then forward
    python benchmarks/musculo_speed.py --current        # also time the current generator (tasks/myo.py, small)

Native MuJoCo on one CPU thread (no MJX: see mjx_models/myoarm.py). Prints the model build time, the
repetition's generation time split into excitations + forward simulation and EMG synthesis, the tracking
error and the onsets. The current generator's per-repetition cost is, unless --current measures it here,
the documented full-scale figure of docs/benchmarks.md (560 repetitions in 37 s, MJX batched on CPU).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

CURRENT_DOC_S = 37.0 / 560  # docs/benchmarks.md, S1 dataset, full scale (2026-12-13)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--open-loop", action="store_true")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--current", action="store_true", help="time tasks/myo.py's small dataset here too")
    args = p.parse_args()

    import jax

    from mjx_models import myoarm
    from tasks import musculo, myo

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arm = myoarm.MyoArm()
    build = time.perf_counter() - t0
    dt = arm.mj_model.opt.timestep
    q = musculo.repetition(np.random.default_rng(0), dt, args.duration)
    mode = "open_loop" if args.open_loop else "feedback"
    t0 = time.perf_counter()
    res = musculo.simulate(arm, q, mode=mode)
    sim = time.perf_counter() - t0
    cfg = myo.default_config()
    traits = myo.user_traits(myo.sample_users(jax.random.PRNGKey(0), 8)[0], cfg)
    t0 = time.perf_counter()
    x = musculo.emg(np.random.default_rng(0), res, arm, traits, session=0, cfg=cfg)
    emg_s = time.perf_counter() - t0
    total = sim + emg_s
    print(f"model build {build:.2f} s (once per process); {len(q)} steps of {dt * 1e3:.0f} ms ({args.duration:.0f} s)")
    print(f"{mode}: excitations + forward {sim:.2f} s ({sim / len(q) * 1e3:.2f} ms/step), EMG {emg_s:.2f} s "
          f"({x.shape[0]} × {x.shape[1]}), total {total:.2f} s per repetition")
    print("tracking RMSE (deg, exo3 joints):", np.round(res.tracking_rmse_deg, 3),
          " max:", np.round(res.tracking_max_deg, 3))
    print(f"peak residual torque {np.abs(res.residual).max():.4f} N·m; peak excitation {res.u.max():.3f}")
    if args.current:
        t0 = time.perf_counter()
        small = myo.small_config()
        myo.make_dataset(small, jax.random.PRNGKey(0))
        cur = (time.perf_counter() - t0) / (small.n_users * len(myo.MOVEMENTS) * small.n_reps)
        print(f"current generator (tasks/myo.py small config, measured here): {cur * 1e3:.1f} ms per repetition "
              f"(repetitions are shorter there); ratio {total / cur:.0f}×")
    print(f"current generator (docs/benchmarks.md, full scale): {CURRENT_DOC_S * 1e3:.0f} ms per repetition; "
          f"ratio {total / CURRENT_DOC_S:.0f}×")


if __name__ == "__main__":
    main()

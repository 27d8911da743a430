"""Wall time of pytest selections under XLA flag variants, each run cold (fresh JAX and dataset caches).

The default suite is compile-bound on CPU (most of its time is XLA compiling programs that then run for
milliseconds), so compiler flags that trade run speed for compile speed change its wall time. Variants run in
rounds (A B C, A B C, ...) so a drift in the host's speed shows up as a drift within one variant's column.
Each variant replaces the flags tests/conftest.py sets for the suite (EXOLAB_TEST_XLA_FLAGS; XLA_FLAGS is unset).

    python benchmarks/suite_flags.py --tests tests/test_exo3.py --variant= --variant=--xla_cpu_use_fusion_emitters=false
"""

import argparse
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).parents[1]


def run_once(tests: list, flags: str, workers: int, slowest: int) -> tuple:
    """One cold pytest run of `tests` with the suite's XLA flags replaced by `flags`; returns (wall s, summary
    line, the `slowest` lines of pytest's --durations report)."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        env.update(EXOLAB_TEST_XLA_FLAGS=flags, EXOLAB_CACHE_DIR=f"{tmp}/exolab",
                   JAX_COMPILATION_CACHE_DIR=f"{tmp}/jax", JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="2")
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--durations={slowest}", *tests]
        if workers > 1:
            cmd += ["-n", str(workers), "--dist", "loadscope"]
        t = time.perf_counter()
        out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t
    lines = out.stdout.strip().splitlines()
    summary = next((ln for ln in reversed(lines) if re.search(r"passed|failed|error", ln)), f"rc {out.returncode}")
    slow = [ln for ln in lines if re.match(r"[0-9.]+s (call|setup|teardown) ", ln)][:slowest]
    return wall, summary.strip("= "), slow


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tests", nargs="+", default=["tests"], help="pytest arguments (files, -k ...)")
    p.add_argument("--variant", action="append", dest="variants", metavar="FLAGS",
                   help="XLA flags, repeatable, written --variant=FLAGS ('' = none); the first is the "
                   "baseline of the ratios (default: none, then --xla_cpu_use_fusion_emitters=false)")
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("-n", "--workers", type=int, default=2, help="pytest-xdist workers (1 = none)")
    p.add_argument("--slowest", type=int, default=8, help="print each run's slowest tests")
    a = p.parse_args(argv)
    a.variants = a.variants or ["", "--xla_cpu_use_fusion_emitters=false"]
    walls = {v: [] for v in a.variants}
    for r in range(a.rounds):
        for v in a.variants:
            wall, summary, slow = run_once(a.tests, v, a.workers, a.slowest)
            walls[v].append(wall)
            print(f"round {r + 1} [{v or 'no flags'}]: {wall:.0f} s ({summary})", *slow, sep="\n    ", flush=True)
    base = sum(walls[a.variants[0]]) / a.rounds
    print(f"\ntests: {' '.join(a.tests)}; {a.workers} worker(s), cold caches\n")
    print("| XLA flags | wall s per round | mean s | vs first |\n|---|---|---|---|")
    for v, w in walls.items():
        m = sum(w) / len(w)
        print(f"| {v or '(none)'} | {', '.join(f'{x:.0f}' for x in w)} | {m:.0f} | {m / base:.2f} |")


if __name__ == "__main__":
    main()

"""How often a jitted, vmapped QR (flax's orthogonal init) deadlocks XLA:CPU, with and without a scheduler flag.

Each run is a fresh Python process (XLA reads XLA_FLAGS at start-up) that either finishes or is counted as hung
after --timeout seconds. Programs: "qr" is the three-line reproducer of docs/development.md (XLA notes), "bilstm"
the Bi-LSTM decoder's init jitted over vmapped keys; "... lax.map" the same over keys mapped one at a time inside the
program.

    python benchmarks/xla_cpu_hang.py --runs 6 [--programs "qr,bilstm lax.map"]
"""

import argparse
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).parents[1]
_KEYS = "(jax.random.split(jax.random.PRNGKey(0), 2)))\n"
_QR = ("import jax, jax.numpy as jnp\n"
       "f = lambda k: [jnp.linalg.qr(jax.random.normal(kk, (64, 64)))[0] for kk in jax.random.split(k, 16)]\n")
_BILSTM = ("import jax, numpy as np\nfrom learners.networks.decoders import make_decoder\n"
           "dec = make_decoder('bilstm', 5, 3)\nx = np.zeros((481, 21), np.float32)\nf = lambda k: dec.init(k, x)\n")
PROGRAMS = {
    "qr": _QR + "jax.block_until_ready(jax.jit(jax.vmap(f))" + _KEYS,
    "bilstm": _BILSTM + "jax.block_until_ready(jax.jit(jax.vmap(f))" + _KEYS,
    "qr lax.map": _QR + "jax.block_until_ready(jax.jit(lambda ks: jax.lax.map(f, ks))" + _KEYS,
    "bilstm lax.map": _BILSTM + "jax.block_until_ready(jax.jit(lambda ks: jax.lax.map(f, ks))" + _KEYS,
}
SETTINGS = {"default": "", "scheduler off": "--xla_cpu_enable_concurrency_optimized_scheduler=false"}


def hangs(program: str, flags: str, runs: int, timeout: float) -> int:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | {"PYTHONPATH": str(ROOT)}
    if flags:
        env["XLA_FLAGS"] = flags
    n = 0
    for _ in range(runs):
        try:
            subprocess.run([sys.executable, "-c", PROGRAMS[program]], env=env, timeout=timeout, check=True,
                           capture_output=True)
        except subprocess.TimeoutExpired:
            n += 1
    return n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=6)
    p.add_argument("--timeout", type=float, default=30.0, help="seconds before a run counts as hung")
    p.add_argument("--programs", default=",".join(PROGRAMS), help=f"comma-separated, of {', '.join(PROGRAMS)}")
    a = p.parse_args()
    unknown = set(a.programs.split(",")) - set(PROGRAMS)
    if unknown:
        p.error(f"unknown --programs {sorted(unknown)}; choose from {', '.join(PROGRAMS)}")
    print("| program | XLA_FLAGS | hung runs |\n|---|---|---|")
    for program in a.programs.split(","):
        for name, flags in SETTINGS.items():
            print(f"| {program} | {flags or name} | {hangs(program, flags, a.runs, a.timeout)} of {a.runs} |",
                  flush=True)


if __name__ == "__main__":
    main()

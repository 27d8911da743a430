"""How often a jitted, vmapped QR (flax's orthogonal init) deadlocks XLA:CPU, with and without a scheduler flag.

Each run is a fresh Python process (XLA reads XLA_FLAGS at start-up) that either finishes or is counted as hung
after --timeout seconds. Programs: "qr" is the README's three-line reproducer, "bilstm" the Bi-LSTM decoder's
init jitted over vmapped keys.

    python benchmarks/xla_cpu_hang.py --runs 6
"""

import argparse
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).parents[1]
PROGRAMS = {
    "qr": "import jax, jax.numpy as jnp\n"
          "f = lambda k: [jnp.linalg.qr(jax.random.normal(kk, (64, 64)))[0] for kk in jax.random.split(k, 16)]\n"
          "jax.block_until_ready(jax.jit(jax.vmap(f))(jax.random.split(jax.random.PRNGKey(0), 2)))\n",
    "bilstm": "import jax, numpy as np\nfrom learners.networks.decoders import make_decoder\n"
              "dec = make_decoder('bilstm', 5, 3)\nx = np.zeros((481, 21), np.float32)\n"
              "jax.block_until_ready(jax.jit(jax.vmap(lambda k: dec.init(k, x)))("
              "jax.random.split(jax.random.PRNGKey(0), 2)))\n",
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
    a = p.parse_args()
    print("| program | XLA_FLAGS | hung runs |\n|---|---|---|")
    for program in PROGRAMS:
        for name, flags in SETTINGS.items():
            print(f"| {program} | {flags or name} | {hangs(program, flags, a.runs, a.timeout)} of {a.runs} |",
                  flush=True)


if __name__ == "__main__":
    main()

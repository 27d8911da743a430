"""Wall time to initialise one decoder parameter set per seed: `Decoder.init_seeds` (one jitted `lax.map`) against
the un-jitted `jax.vmap(dec.init)` it replaced, each in a fresh Python process (compile included), and whether
the two give the same parameters.

    python benchmarks/decoder_init.py [--seeds 2] [--decoders attention_cnn_lstm,bilstm]
"""

import argparse
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

from learners.networks.decoders import DECODERS

ROOT = pathlib.Path(__file__).parents[1]
PROGRAM = """
import sys, time, jax, numpy as np
from learners.networks.decoders import make_decoder
dec, S, how = make_decoder(sys.argv[1], 5, 3), int(sys.argv[2]), sys.argv[3]
x, keys = np.zeros((481, 21), np.float32), jax.random.split(jax.random.PRNGKey(1), S)
t = time.perf_counter()
p = dec.init_seeds(keys, x) if how == "init_seeds" else jax.vmap(lambda k: dec.init(k, x))(keys)
jax.block_until_ready(p)
print(time.perf_counter() - t)
np.savez(sys.argv[4], *jax.tree.leaves(p))
"""


def timed(decoder: str, seeds: int, how: str, out: pathlib.Path) -> float:
    r = subprocess.run([sys.executable, "-c", PROGRAM, decoder, str(seeds), how, str(out)], capture_output=True,
                       text=True, check=True, cwd=ROOT, timeout=600)
    return float(r.stdout.split()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--decoders", default=",".join(DECODERS), help=f"comma-separated, of {', '.join(DECODERS)}")
    a = p.parse_args()
    print(f"{a.seeds} seeds, a fresh process each, compile included")
    print("| decoder | init_seeds s | eager vmap s | ratio | same parameters |\n|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for name in a.decoders.split(","):
            t_new = timed(name, a.seeds, "init_seeds", pathlib.Path(d) / "a.npz")
            t_old = timed(name, a.seeds, "vmap", pathlib.Path(d) / "b.npz")
            with np.load(pathlib.Path(d) / "a.npz") as x, np.load(pathlib.Path(d) / "b.npz") as y:
                same = all(np.array_equal(x[k], y[k]) for k in x.files)
            print(f"| {name} | {t_new:.1f} | {t_old:.1f} | {t_old / t_new:.1f}× | {'bit-equal' if same else 'NO'} |",
                  flush=True)


if __name__ == "__main__":
    main()

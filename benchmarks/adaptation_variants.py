"""Which MAML adaptation to make the default (issue 38): every variant through `exolab personalize`'s whole protocol.

Each variant is one `exolab personalize` run (its own folder under --out; a rerun resumes from the checkpoints and
skips finished variants) with the same data, split, seeds, network and baselines; only MAML's inner loop (at
meta-training and at test) and its outer-loop options change. Pooled + fine-tune adapts with the variant's inner
loop; scratch always trains with Adam, 10 steps at 1e-3. Losses are the final epoch's (never the best along the
way), mean ± SD over seeds, on the test tasks; MAML before adaptation (0 steps) is the "calibration only" row on
NinaPro (whose targets are calibrated per subject for every learner). Writes table.md and results.json under --out
after every variant.

    python benchmarks/adaptation_variants.py --out runs/adaptation            # simulated users, default dataset
    python benchmarks/adaptation_variants.py --data ninapro --out runs/adaptation_ninapro [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib

import numpy as np

from exolab import personalize as P
from learners.maml import MAMLConfig

VARIANTS = {  # MAMLConfig overrides; the study's inner loop (2 SGD steps at 3e-4) unless changed
    "study": {},  # SGD, 2 steps at 3e-4
    "adam10": dict(inner_optimizer="adam", inner_steps=10, inner_lr=1e-3),  # scratch's optimiser
    "maml++": dict(inner_lr_mode="per_layer_step", inner_lr=1e-2, inner_steps=5, multi_step_loss=True,
                   outer_clip=1.0),  # LSLR, 5 steps, multi-step loss, meta-gradient clipped to norm 1
    "meta_sgd": dict(inner_lr_mode="per_param", inner_lr=1e-2),  # learned per-parameter rates, 2 steps
    "anil_adam10": dict(adapt_only="head", inner_optimizer="adam", inner_steps=10, inner_lr=1e-3),
    "sgd_1e-2": dict(inner_lr=1e-2),  # SGD, 2 steps at 1e-2
}


def _ms(v) -> str:
    a = np.asarray(v, float)
    return f"{a.mean():.4g} ± {a.std():.2g}"


def table(results: dict, seeds: int, meta: dict) -> str:
    names = ["maml before adaptation (0 steps)", "maml", "pooled (standalone)", "pooled+fine-tune", "scratch"]
    extra = [n for n in next(iter(results.values()))["final"] if n not in names and n != "maml"]
    cols = names + extra
    rows = ["| variant | " + " | ".join(cols) + " | maml's change by adaptation (tasks improved, Wilcoxon p) |",
            "|" + "---|" * (len(cols) + 2)]
    for v, r in results.items():
        f = {"maml before adaptation (0 steps)": r["maml_before_adaptation"], **r["final"]}
        a = r["adaptation"]["maml"]
        change = f"{100 * (a['mean_a'] / a['mean_b'] - 1):+.2f} % ({a['tasks_a_better']}/{a['n_tasks']}, " \
                 f"{a['p_value']:.2g})"
        rows.append(f"| {v} `{json.dumps(r['variant'])}` | " + " | ".join(_ms(f[c]["mse"]) for c in cols)
                    + f" | {change} |")
    best = min(results, key=lambda v: np.mean(results[v]["final"]["maml"]["mse"]))
    return (f"Test query MSE (z-scored targets², final epoch, mean ± SD over {seeds} seeds) — {meta['source']}; "
            f"{meta['scenario']}.\n\n" + "\n".join(rows) + f"\n\nLowest MAML loss: **{best}**.\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/adaptation")
    p.add_argument("--data", default="synthetic", choices=("synthetic", "ninapro"))
    p.add_argument("--data-dir", help="--data ninapro: the folder of S<n>_A1_E1.mat files")
    p.add_argument("--small", action="store_true", help="the quick simulated dataset")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--eval-every", type=int, default=25)
    p.add_argument("--variants", help="comma-separated subset of: " + ", ".join(VARIANTS))
    args = p.parse_args()
    todo = VARIANTS if not args.variants else {k: VARIANTS[k] for k in args.variants.split(",")}
    out = pathlib.Path(args.out)
    base = P.PersonalizeConfig(data=args.data, data_dir=args.data_dir, small_data=args.small, seeds=args.seeds,
                               kinematics_only=False,
                               maml=dataclasses.replace(P.PersonalizeConfig().maml, epochs=args.epochs,
                                                        eval_every=args.eval_every))
    results = {}
    for i, (name, over) in enumerate(todo.items()):
        cfg = dataclasses.replace(base, maml=dataclasses.replace(base.maml, **over))
        MAMLConfig(**dataclasses.asdict(cfg.maml))  # a bad variant fails before any work
        folder = out / f"v{i}"
        print(f"== {name} → {folder}", flush=True)
        results[name] = P.run(cfg, folder, log=lambda *a: None)
        results[name]["variant"] = over
        text = table(results, args.seeds, results[name]["meta"])
        P.export.atomic_write(out / "table.md", text.encode())
        print(text, flush=True)
        slim = {v: {k: r[k] for k in ("final", "maml_before_adaptation", "adaptation", "variant", "meta")}
                for v, r in results.items()}
        P.export.atomic_write(out / "results.json", (json.dumps(P.export.jsonable(slim), indent=1) + "\n").encode())


if __name__ == "__main__":
    main()

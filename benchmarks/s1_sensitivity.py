"""How sensitive the S1 headline is to the simulated physiology that matters most for it.

    python benchmarks/s1_sensitivity.py --out results/s1_sensitivity            # the small kinematics (CI's)
    python benchmarks/s1_sensitivity.py --scale default --out DIR               # the main job's kinematics
    python benchmarks/s1_sensitivity.py --passive mujoco --out DIR              # MuJoCo's passive muscle curve

The headline question is whether the EMG channels let a predictor beat what the encoders and IMU give without
them. Whether they can depends most on how far the EMG leads the motion (the electromechanical delay), how much
of that lead the causal envelope eats (its low-pass delay), how clean the EMG is (sensor noise) and how much
co-contraction hides the movement's activation. For each variant of the musculoskeletal population
(`MyoConfig(emg_source="musculo")`) this regenerates the dataset (the envelope variant re-processes the base's raw
streams), takes the main job's protocol (new users with new movements; `tasks.myo.scenario_split`, 3 user splits)
and scores the predictors that need no network training on the learners' query windows
(`exolab.personalize.reference_predictors`): constant-acceleration extrapolation of the encoders, and ridge
regression (pooled over the training users, and calibrated on the new user's repetition) on all channels, without
the EMG, and on the encoders alone. MAML and its twin are not rerun per variant (about 5 minutes each here); the
ridge pairs are the field's standard method's version of the same comparison.

Prints and writes table.md, results.json and sensitivity.png to --out.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax
import numpy as np
import scipy.stats

from exolab import personalize
from learners.maml import MAMLConfig
from tasks import myo
from tasks.taskset import from_streams, stats

ENVELOPE_FAST = {"envelope_hz": 10.0, "envelope_order": 2}  # ≈ a quarter of the study envelope's delay
VARIANTS = {  # name: (MyoConfig changes, re-process the base's raw streams instead of simulating)
    "as simulated (EMD 40–90 ms, co-contraction 2–12 %, noise 0.01 mV, 5 Hz 4th-order envelope)": ({}, False),
    "EMD halved (20–45 ms)": ({"emd_s": (0.02, 0.045)}, False),
    "EMD doubled (80–180 ms)": ({"emd_s": (0.08, 0.18)}, False),
    "co-contraction ×3 (6–36 %)": ({"cocontraction": (0.06, 0.36)}, False),
    "sensor noise ×4 (0.04 mV)": ({"noise_mv": 0.04}, False),
    "envelope 10 Hz, 2nd order (lower latency)": (ENVELOPE_FAST, True),
    "EMG from joint torques (the torque population)": ({"emg_source": "torque"}, False),
}
ROWS = {"constant acceleration": "constant acceleration"}
PAIRS = {}  # protocol: (all channels row, no-EMG row): what the EMG adds
for proto, ridge in personalize.RIDGE_NAMES.items():
    PAIRS[proto] = (f"ridge {proto}, all channels", f"ridge {proto}, no EMG")
    ROWS |= {PAIRS[proto][0]: ridge, PAIRS[proto][1]: ridge + personalize.RIDGE_NO_EMG_SUFFIX,
             f"ridge {proto}, encoders only": ridge + personalize.RIDGE_KIN_SUFFIX}


def reprocess(ds: myo.MyoDataset, cfg: myo.MyoConfig) -> myo.MyoDataset:
    """The dataset's raw streams through the causal pipeline of `cfg` (its envelope), as make_dataset would."""
    streams = [[myo.process_repetition(r["emg"], r["gyro"], r["encoders"], cfg) for r in task] for task in ds.raw]
    ts = from_streams(streams, cfg.window, cfg.horizon, cfg.target_stride, ds.tasks.task_names)
    return dataclasses.replace(ds, tasks=ts, raw=None)


def score(ds: myo.MyoDataset, splits: int, mc: MAMLConfig) -> dict:
    """{row: per-split RMSE (deg)} and the paired test of all channels against encoders only, pooled over splits."""
    out = {row: [] for row in ROWS}
    per_task = {row: [] for row in ROWS}
    for seed in range(splits):
        split = myo.scenario_split(ds, "new_users_new_movements", seed=seed)
        st = stats(ds.tasks, split["train_tasks"], split["train_shots"])
        r = personalize.reference_predictors(ds.tasks, split, st, jax.random.PRNGKey(seed), mc)
        for row, name in ROWS.items():
            out[row].append(float(np.mean(r[name]["rmse_deg"])))
            per_task[row].extend(np.asarray(r[name]["per_task"], float).mean(0).tolist())
    for proto, pair in PAIRS.items():
        a, b = (np.asarray(per_task[k]) for k in pair)
        out[f"{proto}: all channels better on"] = f"{int(np.sum(a < b))} of {len(a)}"
        out[f"{proto}: Wilcoxon p"] = float(scipy.stats.wilcoxon(a, b).pvalue) if np.any(a != b) else 1.0
    return out


def plot(results: dict, path: pathlib.Path) -> None:
    """Per variant, what adding the EMG changes in each ridge protocol's RMSE (mean ± SD of the per-split
    differences; left of zero: the EMG helps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    width = 0.8 / len(PAIRS)
    for i, (proto, (with_emg, without)) in enumerate(PAIRS.items()):
        d = [np.subtract(results[n][with_emg], results[n][without]) for n in names]
        ax.barh(np.arange(len(names)) + (i - (len(PAIRS) - 1) / 2) * width, [x.mean() for x in d], width,
                xerr=[x.std() for x in d], label=f"ridge regression, {proto}")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(np.arange(len(names)), [n.split(" (")[0] for n in names])
    ax.invert_yaxis()
    ax.set_xlabel("RMSE with the EMG − without it (deg), unseen users, mean ± SD over user splits")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("S1: what the EMG adds to the IMU and encoders, by simulated physiology")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", choices=("small", "default"), default="small",
                   help="kinematics of myo.small_config() (quicker) or myo.default_config() (the main job's)")
    p.add_argument("--splits", type=int, default=3, help="user splits of the new-users scenario")
    p.add_argument("--passive", choices=myo.PASSIVE_CURVES, default=myo.MyoConfig.passive_curve,
                   help="the passive muscle curve of static optimisation in every variant (MyoConfig.passive_curve)")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/s1_sensitivity"))
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    base = dataclasses.replace(myo.small_config() if args.scale == "small" else myo.default_config(),
                               emg_source="musculo", passive_curve=args.passive)
    mc = personalize.PersonalizeConfig().maml
    results, timing, raw_base = {}, {}, None
    for name, (changes, from_raw) in VARIANTS.items():
        cfg = dataclasses.replace(base, **changes)
        t0 = time.perf_counter()
        if from_raw:
            ds = reprocess(raw_base, cfg)
        else:
            ds = myo.make_dataset(cfg, jax.random.PRNGKey(0), keep_raw=raw_base is None)
            if raw_base is None:
                raw_base = ds
        timing[name] = time.perf_counter() - t0
        results[name] = score(ds, args.splits, mc)
        r = results[name]
        print(f"{name}: " + ", ".join(f"{row} {np.mean(r[row]):.3f}" for row in ROWS) + "; " + ", ".join(
            f"{proto}: all channels better on {r[f'{proto}: all channels better on']} test tasks, "
            f"p = {r[f'{proto}: Wilcoxon p']:.2g}" for proto in PAIRS) + f" (data {timing[name]:.0f} s)", flush=True)
    lines = [f"Joint-angle RMSE (deg), mean ± SD over {args.splits} user splits of the new-users-new-movements "
             f"scenario (`tasks.myo.scenario_split`; 2 unseen users' loaded movements, 14 test tasks per split), "
             f"targets {base.horizon_ms:.0f} ms ahead; {args.scale} kinematics, musculoskeletal EMG unless stated. "
             "Ridge regression pooled over the training users, or calibrated on the new user's one repetition; "
             "paired test: each on all channels against the same without the EMG channels, per test task, "
             "pooled over splits (Wilcoxon signed-rank; tasks where all channels are better, p).", "",
             "| population | " + " | ".join(ROWS) + " | " + " | ".join(f"{p}: all better, p" for p in PAIRS) + " |",
             "|---|" + "---|" * (len(ROWS) + len(PAIRS))]
    for name, r in results.items():
        lines.append(f"| {name} | " + " | ".join(f"{np.mean(r[row]):.3f} ± {np.std(r[row]):.3f}" for row in ROWS)
                     + " | " + " | ".join(f"{r[f'{p}: all channels better on']}, {r[f'{p}: Wilcoxon p']:.2g}"
                                          for p in PAIRS) + " |")
    table = "\n".join(lines)
    print("\n" + table)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "results.json").write_text(json.dumps({"scale": args.scale, "splits": args.splits,
                                                       "results": results, "data_seconds": timing}, indent=1))
    plot(results, args.out / "sensitivity.png")
    print(f"wrote {args.out / 'table.md'}, results.json, sensitivity.png")


if __name__ == "__main__":
    main()

"""The FES study's protocol (S3) over seeds: `exolab rl --env fes` per training arm and seed, then one table.

Each run is `exolab rl --env fes --fes-arm ARM --seed S --out OUT/ARM/seedS` (the study's budget, policy, Table 1
evaluation, voluntary spasm and second subject). A finished run is not rerun: its figures are redrawn from its
results.json; checkpoints are removed. The table gives, per training arm and target, the mean ± SD over seeds of
each seed's mean over its 10 repetitions (settling and smoothness over the settled repetitions, with how many
settled of all), the study's Table 1 beside it, the spasm test, the second subject and the learned arm model's
open-loop error. Writes OUT/summary.md and OUT/results.json.

    python benchmarks/fes_study.py --out results/rl_fes_study --seeds 3                    # legacy PPO
    python benchmarks/fes_study.py --out results/rl_fes_study_current --seeds 3 --ppo-variant current
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import subprocess
import sys

import numpy as np

from exolab.rl_plots import plot_results

# Table 1 of the study: target → (e_abs °, t_set s, sm), each (mean, SD) over its 10 repetitions
STUDY = {"130": ((0.29, 0.17), (1.93, 0.22), (0.12, 0.03)), "140": ((0.47, 0.29), (1.69, 0.31), (0.25, 0.09)),
         "150": ((0.67, 0.24), (1.61, 0.37), (0.30, 0.10)), "160": ((0.53, 0.38), (1.52, 0.34), (0.31, 0.08))}
ARMS = {"model": "learned arm model (the study's protocol)", "mjx": "MJX arm itself"}
MEASURES = ("abs_error_deg", "settling_s", "smoothness", "hold_biceps_us", "hold_triceps_us")


def run(arm: str, seed: int, out: pathlib.Path, variant: str | None = None) -> dict:
    d = out / arm / f"seed{seed}"
    if not (d / "results.json").is_file():
        subprocess.run([sys.executable, "-m", "exolab.cli", "rl", "--env", "fes", "--fes-arm", arm, "--seed",
                        str(seed), "--out", str(d), *(["--ppo-variant", variant] if variant else [])], check=True)
        shutil.rmtree(d / "checkpoints", ignore_errors=True)
    r = json.loads((d / "results.json").read_text())
    plot_results(r, d)  # the figures from the stored results, with today's plotting code
    return r


def per_seed(rs: list[dict], part: str | None = None) -> dict:
    """target → measure → {mean, sd over seeds of the per-seed means, settled: (n settled, n repetitions)}."""
    out = {}
    for tg in STUDY:
        out[tg] = {}
        for m in MEASURES:
            evs = [r["evaluation"] if part is None else r["evaluation"][part] for r in rs]
            means = [e["table1"][tg][m]["mean"] for e in evs]
            v = np.asarray([x for x in means if x is not None], float)
            out[tg][m] = {"mean": float(v.mean()) if v.size else None, "sd": float(v.std()) if v.size else None,
                          "seeds": len(v), "settled": sum(e["table1"][tg]["settling_s"]["n_valid"] for e in evs),
                          "repetitions": sum(len(e["repetitions"][tg]) for e in evs)}
    return out


def _pm(x: dict, fmt: str = ".2f") -> str:
    """mean ± SD over seeds; a value from one seed alone is marked so."""
    if x["mean"] is None:
        return "—"
    return f"{x['mean']:{fmt}} (1 seed)" if x["seeds"] == 1 else f"{x['mean']:{fmt}} ± {x['sd']:{fmt}}"


def table(agg: dict) -> list[str]:
    lines = ["| training arm | target | e_abs ° | t_set s (settled) | sm | hold PW biceps / triceps µs |",
             "|---|---|---|---|---|---|"]
    for tg, (e, t, sm) in STUDY.items():
        lines.append(f"| the study's Table 1 (real arm) | {tg}° | {e[0]:.2f} ± {e[1]:.2f} | {t[0]:.2f} ± {t[1]:.2f} "
                     f"| {sm[0]:.2f} ± {sm[1]:.2f} | high, co-contraction |")
    for arm, a in agg.items():
        for tg, m in a.items():
            st = m["settling_s"]
            lines.append(f"| {ARMS[arm]} | {tg}° | {_pm(m['abs_error_deg'])} | {_pm(st)} ({st['settled']}/"
                         f"{st['repetitions']}) | {_pm(m['smoothness'])} | {_pm(m['hold_biceps_us'], '.0f')} / "
                         f"{_pm(m['hold_triceps_us'], '.0f')} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/rl_fes_study")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--arms", default="model,mjx")
    ap.add_argument("--ppo-variant", choices=("current", "legacy"), default=None,
                    help="PPO's algorithm (exolab rl --ppo-variant; default: the environment's)")
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    seeds = list(range(args.seeds))
    runs = {arm: [run(arm, s, out, args.ppo_variant) for s in seeds] for arm in args.arms.split(",")}
    agg = {arm: per_seed(rs) for arm, rs in runs.items()}
    transfer = {arm: per_seed(rs, "second_subject") for arm, rs in runs.items()}
    spasm = {arm: {k: [r["evaluation"]["spasm"][k] for r in rs] for k in ("peak_deviation_deg", "angle_2s_after_deg",
                                                                          "final_abs_error_deg")}
             for arm, rs in runs.items()}
    open_loop = [r["arm_model"]["open_loop"] for r in runs.get("model", [])]
    wall = {arm: [r["train_wall_s"] for r in rs] for arm, rs in runs.items()}
    r0 = next(iter(runs.values()))[0]
    ms = lambda v: f"{np.mean(v):.2f} ± {np.std(v):.2f}"  # noqa: E731
    variant = r0.get("ppo_variant") or "legacy"  # runs older than the variants were made with LEGACY
    lines = [f"# The FES study's protocol: PPO ({variant}), {r0['env_steps']:,} env-steps (750 episodes of 60 "
             f"steps), seeds {seeds}", "",
             "Evaluated on the MJX arm, 10 repetitions per target from 120° ± 2°; mean ± SD over seeds of each "
             f"seed's mean; t_set within ±{r0['evaluation']['settling_band_deg']:g}° to the end of the 3 s trial, sm "
             "over [0, t_set], e_abs the final error.", ""] + table(agg)
    lines += ["", f"Voluntary spasm ({r0['evaluation']['spasm']['onset_s']} s after stimulation onset, reaching 140°), "
              "over seeds:", "", "| training arm | peak deviation ° | angle 2 s later ° | final abs. error ° |",
              "|---|---|---|---|"]
    lines += [f"| {ARMS[arm]} | {ms(s['peak_deviation_deg'])} | {ms(s['angle_2s_after_deg'])} | "
              f"{ms(s['final_abs_error_deg'])} |" for arm, s in spasm.items()]
    lines += ["", "The same policies on the second subject's arm (`second_subject()`), trained on the first:", ""]
    lines += table(transfer)[:2] + [line for line in table(transfer)[2:] if "Table 1" not in line]
    if open_loop:
        lines += ["", "Learned arm model against the MJX arm over whole open-loop rollouts (32 held-out piecewise-"
                  f"constant stimulation sequences of 3 s from 120°), over seeds: RMSE "
                  f"{ms([o['rmse_deg_mean'] for o in open_loop])}°, final error "
                  f"{ms([o['final_deg_mean'] for o in open_loop])}°, max {ms([o['max_deg_mean'] for o in open_loop])}°"
                  f"; one-step validation RMSE {ms([r['arm_model']['val_rmse_deg'] for r in runs['model']])}°."]
    lines += ["", "Training wall time per seed (s): " + "; ".join(f"{arm} {ms(w)}" for arm, w in wall.items())]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    (out / "results.json").write_text(json.dumps({"seeds": seeds, "table1": agg, "second_subject": transfer,
                                                  "spasm": spasm, "open_loop": open_loop, "train_wall_s": wall,
                                                  "study": STUDY}, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""exolab's PPO against Brax's own `ppo.train`, side by side on Brax's environments, in the same process.

Both trainers get Brax's published hyper-parameters for each environment (its training colab: discounting,
learning rate, entropy cost, reward scaling, unroll length, minibatches, updates per batch, action repeat,
normalised observations), Brax's default networks (policy 4×32, value 5×256, swish) and clip ratio 0.3, the same
number of environments and the same environment steps per update (`batch_size · num_minibatches · unroll_length ·
action_repeat`; `--num-envs` below 2048 scales `batch_size` by the same factor, so each environment runs as many
unrolls per update as at Brax's scale). Ours trains all seeds as one vmapped program; Brax's trainer runs one seed
after the other. Both are evaluated at the same environment steps by the same measure: the return of one
`episode_length` episode per evaluation environment with the deterministic policy (tanh of the mean; Brax:
`deterministic_eval=True`). Wall time includes compilation and evaluation for both.

Variants of ours (ablations) run in the same process: `--variant NAME` for a preset (`legacy`: the earlier
purejaxrl-style behaviour, `learners.ppo.LEGACY`; `brax`: Brax's own GAE choices, `learners.ppo.BRAX`), or
`--variant NAME:key=value,key=value` for `PPOConfig` fields on top of ours (e.g. `clip_value=True`).

Brax 0.14.2's trainer calls `jax.device_put_replicated`, removed in jax 0.10: on such a jax this script defines it
through `jax.device_put` with a `NamedSharding` before Brax's trainer is imported (DESIGN.md).

    python benchmarks/ppo_vs_brax.py --envs inverted_pendulum --seeds 3 --steps 500000 --num-envs 128 \\
        --out results/ppo_vs_brax_cpu
    python benchmarks/ppo_vs_brax.py --envs inverted_pendulum,inverted_double_pendulum,reacher --num-envs 2048 \\
        --steps 2000000 --out /tmp/ppo_vs_brax_gpu        # Brax's scale, on a GPU
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import functools
import json
import os
import pathlib
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from learners.ppo import BRAX, LEGACY, PPOConfig, make_inference_fn, make_train
from learners.rl_eval import episode_returns

# Brax's published settings (brax/training colab; `num_timesteps` is its full budget, for reference only).
BRAX_HP: dict[str, dict] = {
    "inverted_pendulum": dict(num_timesteps=2_000_000, reward_scaling=10, episode_length=1000, action_repeat=1,
                              unroll_length=5, num_minibatches=32, num_updates_per_batch=4, discounting=0.97,
                              learning_rate=3e-4, entropy_cost=1e-2, num_envs=2048, batch_size=1024),
    "inverted_double_pendulum": dict(num_timesteps=20_000_000, reward_scaling=10, episode_length=1000,
                                     action_repeat=1, unroll_length=5, num_minibatches=32, num_updates_per_batch=4,
                                     discounting=0.97, learning_rate=3e-4, entropy_cost=1e-2, num_envs=2048,
                                     batch_size=1024),
    "reacher": dict(num_timesteps=50_000_000, reward_scaling=5, episode_length=1000, action_repeat=4,
                    unroll_length=50, num_minibatches=32, num_updates_per_batch=8, discounting=0.95,
                    learning_rate=3e-4, entropy_cost=1e-3, num_envs=2048, batch_size=256),
}
NETWORK = dict(policy_hidden_layer_sizes=(32,) * 4, value_hidden_layer_sizes=(256,) * 5)  # Brax's defaults
CLIP_EPS, GAE_LAMBDA = 0.3, 0.95  # Brax's defaults, given to both
PRESETS = {"ours": {}, "legacy": LEGACY, "brax": {k: BRAX[k] for k in ("truncation", "advantage")}}


def _shim_device_put_replicated() -> None:
    if hasattr(jax, "device_put_replicated"):
        return
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    def device_put_replicated(x, devices):
        sh = NamedSharding(Mesh(np.array(devices), ("d",)), P("d"))
        return jax.tree.map(lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sh), x)

    jax.device_put_replicated = device_put_replicated


def scaled_hp(env_name: str, num_envs: int, batch_size: int | None) -> dict:
    hp = dict(BRAX_HP[env_name])
    hp["batch_size"] = batch_size or max(1, hp["batch_size"] * num_envs // hp["num_envs"])
    hp["num_envs"] = num_envs
    if hp["batch_size"] * hp["num_minibatches"] % num_envs:
        raise ValueError(f"batch_size {hp['batch_size']} × num_minibatches must be divisible by num_envs {num_envs}")
    return hp


def steps_per_update(hp: dict) -> int:
    return hp["batch_size"] * hp["num_minibatches"] * hp["unroll_length"] * hp["action_repeat"]


def schedule(hp: dict, steps: int, num_evals: int) -> tuple[int, int]:
    """(updates between evaluations, updates in all) exactly as Brax's `ppo.train` computes them."""
    per_eval = int(np.ceil(steps / ((num_evals - 1) * steps_per_update(hp))))
    return per_eval, per_eval * (num_evals - 1)


def ours_config(hp: dict, total_updates: int, overrides: dict) -> PPOConfig:
    num_steps = hp["batch_size"] * hp["num_minibatches"] // hp["num_envs"] * hp["unroll_length"]
    base = dict(num_envs=hp["num_envs"], num_steps=num_steps,
                total_timesteps=total_updates * hp["num_envs"] * num_steps,
                update_epochs=hp["num_updates_per_batch"], num_minibatches=hp["num_minibatches"],
                gamma=hp["discounting"], gae_lambda=GAE_LAMBDA, clip_eps=CLIP_EPS, ent_coef=hp["entropy_cost"],
                vf_coef=0.5, lr=hp["learning_rate"], reward_scale=hp["reward_scaling"], normalize_obs=True,
                actor_hidden=NETWORK["policy_hidden_layer_sizes"], critic_hidden=NETWORK["value_hidden_layer_sizes"],
                activation="swish", unroll_length=hp["unroll_length"])
    return PPOConfig(**{**base, **overrides})


def make_env(env_name: str, backend: str):
    from brax import envs

    return envs.get_environment(env_name, backend=backend)


def run_ours(env_name: str, hp: dict, backend: str, seeds: int, steps: int, num_evals: int, eval_envs: int,
             overrides: dict, log) -> dict:
    from brax.envs.wrappers.training import EpisodeWrapper

    per_eval, total = schedule(hp, steps, num_evals)
    env = EpisodeWrapper(make_env(env_name, backend), hp["episode_length"], hp["action_repeat"])
    cfg = ours_config(hp, total, overrides)
    ppo = make_train(cfg, env)
    horizon = hp["episode_length"] // hp["action_repeat"]

    def evaluate(ts, key):
        def one(params, stats):
            pol = make_inference_fn(ppo)(params, stats)
            return episode_returns(env, pol, jax.random.split(key, eval_envs), horizon)[0]

        return jax.vmap(one)(ts.params, ts.obs_stats)  # (seeds, eval_envs)

    t0, c0 = time.perf_counter(), time.process_time()
    init = jax.jit(jax.vmap(ppo.init))
    chunk = jax.jit(jax.vmap(lambda ts: ppo.iterate(ts, per_eval)[0]))
    ev = jax.jit(evaluate)
    ts = init(jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds)))
    curve, chunk_s = [], []
    key = jax.random.PRNGKey(10_000)

    def record(n_updates):
        r = np.asarray(ev(ts, jax.random.fold_in(key, n_updates))).mean(1)
        curve.append({"env_steps": n_updates * steps_per_update(hp), "wall_s": time.perf_counter() - t0,
                      "cpu_s": time.process_time() - c0, "load1": os.getloadavg()[0],
                      "returns": r.tolist()})
        log(f"  ours {curve[-1]['env_steps']:>10,} steps {curve[-1]['wall_s']:7.1f} s  return "
            f"{r.mean():8.1f} ± {r.std():6.1f}")

    record(0)
    for i in range(num_evals - 1):
        t = time.perf_counter()
        ts = chunk(ts)
        jax.block_until_ready(ts.params)
        chunk_s.append(time.perf_counter() - t)
        record((i + 1) * per_eval)
    # steady-state training throughput: all seeds' env steps of the chunks after the first (which compiles)
    late = chunk_s[1:] or chunk_s
    sps = seeds * per_eval * steps_per_update(hp) * len(late) / sum(late)
    return {"curve": curve, "sps_all_seeds": sps, "sps_per_seed": sps / seeds,
            "config": {k: v for k, v in dataclasses.asdict(cfg).items()}}


def run_brax(env_name: str, hp: dict, backend: str, seeds: int, steps: int, num_evals: int, eval_envs: int,
             log) -> dict:
    _shim_device_put_replicated()
    from brax.training.agents.ppo import networks as brax_networks
    from brax.training.agents.ppo import train as brax_ppo

    per_eval, total = schedule(hp, steps, num_evals)
    curves, sps = [], []
    t_start = time.perf_counter()
    for seed in range(seeds):
        env = make_env(env_name, backend)
        curve, t0, c0 = [], time.perf_counter(), time.process_time()
        last = {}

        def progress(step, metrics, curve=curve, t0=t0, c0=c0, last=last, seed=seed):
            curve.append((int(step), time.perf_counter() - t0, float(metrics["eval/episode_reward"]),
                          time.process_time() - c0, os.getloadavg()[0]))
            last.update(metrics)
            log(f"  brax seed {seed} {int(step):>10,} steps {curve[-1][1]:7.1f} s  return {curve[-1][2]:8.1f}")

        brax_ppo.train(
            environment=env, num_timesteps=steps, episode_length=hp["episode_length"],
            action_repeat=hp["action_repeat"], num_envs=hp["num_envs"], batch_size=hp["batch_size"],
            num_minibatches=hp["num_minibatches"], unroll_length=hp["unroll_length"],
            num_updates_per_batch=hp["num_updates_per_batch"], learning_rate=hp["learning_rate"],
            entropy_cost=hp["entropy_cost"], discounting=hp["discounting"], reward_scaling=hp["reward_scaling"],
            gae_lambda=GAE_LAMBDA, clipping_epsilon=CLIP_EPS, normalize_observations=True, num_evals=num_evals,
            num_eval_envs=eval_envs, deterministic_eval=True, seed=seed, progress_fn=progress,
            network_factory=functools.partial(brax_networks.make_ppo_networks, **NETWORK))
        if curve[-1][0] != total * steps_per_update(hp):
            raise AssertionError(f"Brax ran {curve[-1][0]} steps, expected {total * steps_per_update(hp)}")
        curves.append(curve)
        sps.append(float(last.get("training/sps", np.nan)))
    # the same record layout as ours: one row per evaluation, returns per seed; wall time of the seeds in sequence
    offsets = np.cumsum([0.0] + [c[-1][1] for c in curves[:-1]])
    rows = [{"env_steps": curves[0][i][0], "wall_s": float(np.mean([c[i][1] for c in curves])),
             "wall_s_sequential": float(offsets[-1] + curves[-1][i][1]),
             "returns": [c[i][2] for c in curves], "cpu_s": float(np.sum([c[i][3] for c in curves])),
             "load1": float(np.mean([c[i][4] for c in curves]))} for i in range(len(curves[0]))]
    return {"curve": rows, "sps_per_seed": float(np.nanmean(sps)), "sps_all_seeds": float(np.nanmean(sps)),
            "total_wall_s": time.perf_counter() - t_start}


def first_reach(curve: list[dict], threshold: float) -> list[tuple[int, float] | None]:
    """Per seed, the first (env steps, wall s) at which the return is ≥ threshold."""
    n = len(curve[0]["returns"])
    out = []
    for s in range(n):
        hit = next(((r["env_steps"], r["wall_s"]) for r in curve if r["returns"][s] >= threshold), None)
        out.append(hit)
    return out


def threshold_of(brax_curve: list[dict], tol: float) -> float:
    """(1 − tol) of the way from Brax's mean return before training to its final mean return: 0.95 of Brax's gain
    (for inverted_pendulum 24.2 -> 1000: 951.2), defined whatever the sign of the returns (reacher's are < 0)."""
    start, final = (float(np.mean(brax_curve[i]["returns"])) for i in (0, -1))
    return start + (1 - tol) * (final - start)


def summarise(env_name: str, res: dict, tol: float, threshold: float | None = None) -> list[dict]:
    if threshold is None and "brax" in res:
        threshold = threshold_of(res["brax"]["curve"], tol)
    rows = []
    for who, r in res.items():
        final = np.asarray(r["curve"][-1]["returns"])
        row = {"env": env_name, "trainer": who, "final_mean": float(final.mean()), "final_sd": float(final.std()),
               "sps_per_seed": r["sps_per_seed"], "sps_all_seeds": r["sps_all_seeds"], "threshold": threshold}
        c = r["curve"]
        if len(c) > 2 and "cpu_s" in c[1]:
            # all seeds' env steps (training, with the evaluations between) per second of this process's CPU time,
            # from the second evaluation on (compilation excluded): less sensitive to other jobs than wall time
            row["steps_per_cpu_s"] = len(final) * (c[-1]["env_steps"] - c[1]["env_steps"]) / (c[-1]["cpu_s"]
                                                                                             - c[1]["cpu_s"])
            row["load1_mean"] = float(np.mean([x["load1"] for x in c[1:]]))
        if threshold is not None:
            hits = first_reach(r["curve"], threshold)
            row["reached"] = sum(h is not None for h in hits)
            row["seeds"] = len(hits)
            got = [h for h in hits if h is not None]
            row["steps_to_threshold"] = [h[0] if h else None for h in hits]
            row["steps_to_threshold_mean"] = float(np.mean([h[0] for h in got])) if got else None
            row["wall_to_threshold_mean"] = float(np.mean([h[1] for h in got])) if got else None
        rows.append(row)
    if "brax" in res:
        b = next(x for x in rows if x["trainer"] == "brax")
        for x in rows:
            x["steps_ratio_vs_brax"] = (x["steps_to_threshold_mean"] / b["steps_to_threshold_mean"]
                                        if x.get("steps_to_threshold_mean") and b.get("steps_to_threshold_mean")
                                        and x["reached"] == x["seeds"] else None)
            x["sps_ratio_vs_brax"] = x["sps_all_seeds"] / b["sps_per_seed"]
            if "steps_per_cpu_s" in x and "steps_per_cpu_s" in b:
                x["cpu_ratio_vs_brax"] = x["steps_per_cpu_s"] / b["steps_per_cpu_s"]
    return rows


def fmt_table(rows: list[dict]) -> str:
    out = ["| env | trainer | final return (mean ± SD) | threshold | seeds reaching thr | env steps to thr, per seed | "
           "mean | wall s to thr | steps ratio vs brax | train env-steps/s (all seeds) | sps ratio vs brax | "
           "env steps per CPU-s (train + eval) | ratio vs brax | load avg |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        f = lambda v, p="{:,.0f}": "—" if v is None else p.format(v)
        per_seed = " / ".join("never" if v is None else f"{v:,}" for v in x.get("steps_to_threshold") or []) or "—"
        out.append(f"| {x['env']} | {x['trainer']} | {x['final_mean']:.1f} ± {x['final_sd']:.1f} | "
                   f"{f(x.get('threshold'), '{:.1f}')} | {x.get('reached', '—')}/{x.get('seeds', '—')} | {per_seed} | "
                   f"{f(x.get('steps_to_threshold_mean'))} | "
                   f"{f(x.get('wall_to_threshold_mean'), '{:.0f}')} | {f(x.get('steps_ratio_vs_brax'), '{:.2f}')} | "
                   f"{x['sps_all_seeds']:,.0f} | {f(x.get('sps_ratio_vs_brax'), '{:.2f}')} | "
                   f"{f(x.get('steps_per_cpu_s'))} | {f(x.get('cpu_ratio_vs_brax'), '{:.2f}')} | "
                   f"{f(x.get('load1_mean'), '{:.1f}')} |")
    return "\n".join(out)


def plot(all_res: dict, out: pathlib.Path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(all_res), 2, figsize=(11, 3.4 * len(all_res)), squeeze=False)
    for row, (env_name, res) in zip(axes, all_res.items(), strict=True):
        for who, r in res.items():
            x = np.asarray([c["env_steps"] for c in r["curve"]])
            w = np.asarray([c["wall_s"] for c in r["curve"]])
            y = np.asarray([c["returns"] for c in r["curve"]])
            m, s = y.mean(1), y.std(1)
            for ax, xs in zip(row, (x, w), strict=True):
                ax.plot(xs, m, label=who)
                ax.fill_between(xs, m - s, m + s, alpha=0.2)
        row[0].set(title=env_name, xlabel="environment steps", ylabel="return (deterministic policy)")
        row[1].set(title=f"{env_name} (ours: all seeds at once; brax: per seed)", xlabel="wall s")
        row[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / "ppo_vs_brax.png"
    fig.savefig(path, dpi=110)
    return path


def write_summary(out: pathlib.Path, header: str, rows: list[dict]) -> str:
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
        w.writeheader()
        w.writerows(rows)
    table = fmt_table(rows)
    (out / "summary.md").write_text(f"{header}\n\n{table}\n")
    return table


def resummarise(out: pathlib.Path, tol: float, threshold: float | None = None) -> None:
    """Recompute summary.md/csv, results.json's summary and the plot from the curves stored in out/results.json."""
    data = json.loads((out / "results.json").read_text())
    for res in data["results"].values():
        if "brax" in res and "total_wall_s" not in res["brax"]:  # the `brax` preset of ours, before it was relabelled
            res["brax_gae"] = res.pop("brax")
    data["summary"] = [r for env_name, res in data["results"].items() for r in summarise(env_name, res, tol, threshold)]
    (out / "results.json").write_text(json.dumps(data, indent=1, default=str))
    print(write_summary(out, data["header"], data["summary"]))
    print(f"plot: {plot(data['results'], out)}")


def parse_variant(spec: str) -> tuple[str, dict]:
    """(row label, PPOConfig overrides). The label "brax" is kept for Brax's own trainer: the `brax` preset of ours
    is labelled "brax_gae"."""
    name, _, rest = spec.partition(":")
    if name in PRESETS and not rest:
        return ("brax_gae" if name == "brax" else name), dict(PRESETS[name])
    if name == "brax":
        raise SystemExit("--variant brax:... : the label brax is Brax's trainer's; name the variant otherwise")
    over = {}
    for item in filter(None, rest.split(",")):
        k, _, v = item.partition("=")
        if k not in {f.name for f in dataclasses.fields(PPOConfig)}:
            raise SystemExit(f"unknown PPOConfig field {k!r} in --variant {spec}")
        try:
            over[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            over[k] = v
    return name, over


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="inverted_pendulum", help=f"comma-separated, of {', '.join(BRAX_HP)}")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--steps", default="500000",
                   help="environment-step budget per training and seed: one number, or one per --envs (comma list)")
    p.add_argument("--num-envs", type=int, default=128)
    p.add_argument("--batch-size", type=int, default=None, help="Brax batch_size (default: scaled with --num-envs)")
    p.add_argument("--num-evals", type=int, default=11, help="evaluations, the first before training (Brax's)")
    p.add_argument("--eval-envs", type=int, default=128, help="episodes per evaluation")
    p.add_argument("--backend", default="mjx")
    p.add_argument("--variant", action="append", default=[], metavar="NAME[:key=value,...]",
                   help="a variant of ours (repeatable); default: ours")
    p.add_argument("--no-brax", action="store_true")
    p.add_argument("--tol", type=float, default=0.05,
                   help="threshold: (1 − tol) of the way from Brax's mean return before training to its final one")
    p.add_argument("--threshold", type=float, default=None,
                   help="the return to reach, instead of one from Brax's curve (e.g. with --no-brax)")
    p.add_argument("--compile-cache", type=pathlib.Path, default=None,
                   help="JAX persistent compilation cache (Brax's trainer compiles each seed anew; with a cache its "
                        "later seeds reuse the first's programs; wall times to threshold include less compilation)")
    p.add_argument("--resummarise", action="store_true",
                   help="no training: recompute the table from --out/results.json (its stored curves)")
    p.add_argument("--out", type=pathlib.Path, required=True)
    a = p.parse_args()
    if a.resummarise:
        return resummarise(a.out, a.tol, a.threshold)
    if a.compile_cache is not None:
        jax.config.update("jax_compilation_cache_dir", str(a.compile_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    a.out.mkdir(parents=True, exist_ok=True)
    logf = open(a.out / "log.txt", "a")

    def log(msg):
        print(msg, flush=True)
        logf.write(msg + "\n")
        logf.flush()

    import brax

    header = (f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), {platform.processor() or ''} "
              f"jax {jax.__version__}, brax {brax.__version__}; seeds {a.seeds}, steps {a.steps}, "
              f"num_envs {a.num_envs}, eval episodes {a.eval_envs}, backend {a.backend}")
    log(header)
    variants = [parse_variant(v) for v in (a.variant or ["ours"])]
    all_res, rows = {}, []
    env_names = a.envs.split(",")
    budgets = [int(float(x)) for x in a.steps.split(",")]
    if len(budgets) not in (1, len(env_names)):
        raise SystemExit("--steps takes one number or one per environment")
    for env_name, steps in zip(env_names, budgets * len(env_names) if len(budgets) == 1 else budgets, strict=False):
        hp = scaled_hp(env_name, a.num_envs, a.batch_size)
        per_eval, total = schedule(hp, steps, a.num_evals)
        log(f"{env_name}: {hp} — {steps_per_update(hp):,} env steps per update, {total} updates "
            f"({total * steps_per_update(hp):,} env steps), an evaluation every {per_eval}")
        res = {}
        for name, over in variants:
            log(f" ours [{name}] {over}")
            res[name] = run_ours(env_name, hp, a.backend, a.seeds, steps, a.num_evals, a.eval_envs, over, log)
        if not a.no_brax:
            log(" brax ppo.train")
            res["brax"] = run_brax(env_name, hp, a.backend, a.seeds, steps, a.num_evals, a.eval_envs, log)
        all_res[env_name] = res
        for summary in (rows, rows + summarise(env_name, res, a.tol, a.threshold)):
            # the curves first, so that --resummarise can rebuild the table whatever happens next
            (a.out / "results.json").write_text(json.dumps(
                {"header": header, "variants": dict(variants), "results": all_res, "summary": summary}, indent=1,
                default=str))
        rows = summary
    table = write_summary(a.out, header, rows)
    log("\n" + table)
    log(f"plot: {plot(all_res, a.out)}")


if __name__ == "__main__":
    main()

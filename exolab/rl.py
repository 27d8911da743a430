"""`exolab rl`: train PPO on one environment, evaluate it the way its study did, plot, export the policy.

Evaluations: CartPole/MountainCar — greedy return over 10 episodes; FES reach — the study's Table 1
(absolute error, settling time, smoothness; 10 repetitions per test target with a ±2° start jitter) and the
spasm test on the MJX arm, whichever arm it was trained on, and the same on a second subject's arm
(`mjx_models.fes_elbow.second_subject`); laparoscope — success rate over 10 trials in each of the
environment's target regions (`lap_reach`: roll/pitch quadrant × insertion depth; `lap_reach_shaped`: the four
quadrants); car — success and collisions over 20 episodes (`car_nav`: the thesis's appendix B, also how its
episodes ended; `car_nav_shaped`: the earlier variant). `lap_reach` and `car_nav` are the thesis's environments,
the `_shaped` ones the variants the recorded S4 results used (docs/s4_laparoscope.md).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
from collections.abc import Callable
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from exolab.progress import Progress
from learners import export, qppo
from learners.checkpoint import Checkpointer
from learners.ppo import PPOConfig, legacy_config, make_inference_fn, make_train
from learners.qppo import QPPOConfig, thesis_ppo
from learners.qppo import legacy_config as qppo_legacy_config
from learners.rl_eval import episode_returns
from mjx_models.fes_elbow import FesElbow, second_subject
from tasks.rl import make
from tasks.rl.fes_reach import FesReach, evaluate_study
from tasks.rl.lap_reach import LapReach

ENV_CHOICES = ("cartpole", "mountaincar", "fes", "lap_reach", "lap_reach_shaped", "car_nav", "car_nav_shaped")
LAP_ENVS = ("lap_reach", "lap_reach_shaped")
CAR_ENVS = ("car_nav", "car_nav_shaped")

# Each environment's PPO hyper-parameters; the algorithm's own choices come from `PPOConfig()` (Brax-matching,
# docs/ppo_vs_brax.md: "current") or from the earlier behaviour `learners.ppo.LEGACY` ("legacy").
ENV_PPO: dict[str, dict] = {
    "cartpole": dict(num_envs=4, num_steps=128, total_timesteps=300_000),
    "mountaincar": dict(num_envs=16, num_steps=128, total_timesteps=1_000_000, ent_coef=0.01),
    # the study's budget and policy: 750 iterations of one 60-step episode (45,000 steps); 2×10 tanh units with a
    # tanh output layer as the mean of a Gaussian (rllab's GaussianMLPPolicy), γ = 0.99
    "fes": dict(num_envs=1, num_steps=60, total_timesteps=45_000, lr=1e-3, actor_hidden=(10, 10), ent_coef=0.0,
                update_epochs=10, num_minibatches=1, clip_value=False, init_log_std=-0.5, distribution="tanh_mean"),
    "lap_reach": dict(num_envs=256, num_steps=128, total_timesteps=5_000_000, lr=3e-4, ent_coef=0.0,
                      update_epochs=4, num_minibatches=8, clip_value=False, reward_scale=0.05, gamma=0.99,
                      actor_hidden=(256, 256), critic_hidden=(256, 256)),
    "car_nav": dict(num_envs=256, num_steps=64, total_timesteps=5_000_000, lr=3e-4, ent_coef=0.0, num_minibatches=8,
                    clip_value=False, reward_scale=0.1, actor_hidden=(256, 256), critic_hidden=(256, 256)),
}
# the shaped variants train with the settings their recorded results used; the thesis's environments take the same
# settings (not tuned for them)
ENV_PPO["lap_reach_shaped"] = ENV_PPO["lap_reach"]
ENV_PPO["car_nav_shaped"] = ENV_PPO["car_nav"]
# the algorithm each environment trains with by default: the recorded results were made with LEGACY, and an
# environment keeps it until its results are rerun with the current PPO
DEFAULT_VARIANT: dict[str, str] = {env: "legacy" for env in ENV_PPO}


def ppo_defaults(env: str, variant: str | None = None) -> PPOConfig:
    """`env`'s PPO config with the algorithm of `variant` ("current": `PPOConfig()`'s, "legacy": `LEGACY`'s;
    None: the environment's default, `DEFAULT_VARIANT`)."""
    variant = variant or DEFAULT_VARIANT[env]
    if variant not in ("current", "legacy"):
        raise ValueError(f"ppo_variant must be 'current' or 'legacy', got {variant!r}")
    return (PPOConfig if variant == "current" else legacy_config)(**ENV_PPO[env])


DEFAULTS: dict[str, PPOConfig] = {env: ppo_defaults(env) for env in ENV_PPO}


@dataclasses.dataclass(frozen=True)
class RLRun:
    env: str = "cartpole"
    ppo: PPOConfig = DEFAULTS["cartpole"]
    fes_arm: str = "model"  # FES training arm: "model" (the study's learned arm) or "mjx"
    seed: int = 0
    algo: str = "ppo"  # or "qppo"
    devices: int | None = None  # split the environments over this many devices (PPO); None: one device
    qppo_variant: str = "thesis"  # Q-PPO: "thesis" (Table V, `learners.qppo.QPPOConfig()`) or "legacy"
    ppo_variant: str | None = None  # PPO's algorithm: "current", "legacy" or None (the environment's default)


def config_for(env: str, **overrides) -> RLRun:
    """The default run for `env` with PPO fields in `overrides` (e.g. total_timesteps, num_envs) replaced."""
    if env not in DEFAULTS:
        raise ValueError(f"unknown environment {env!r}; choose one of {', '.join(ENV_CHOICES)}")
    ppo_fields = {f.name for f in dataclasses.fields(PPOConfig)}
    bad = set(overrides) - ppo_fields - {"fes_arm", "seed", "algo", "devices", "qppo_variant", "ppo_variant"}
    if bad:
        raise ValueError(f"unknown option(s) {sorted(bad)}")
    rest = {k: v for k, v in overrides.items() if k not in ppo_fields}
    if rest.get("algo", "ppo") not in ("ppo", "qppo"):
        raise ValueError(f"algo must be 'ppo' or 'qppo', got {rest['algo']!r}")
    if rest.get("qppo_variant", "thesis") not in ("thesis", "legacy"):
        raise ValueError(f"qppo_variant must be 'thesis' or 'legacy', got {rest['qppo_variant']!r}")
    base = ppo_defaults(env, rest.get("ppo_variant"))
    rest["ppo_variant"] = rest.get("ppo_variant") or DEFAULT_VARIANT[env]
    if rest.get("algo") == "qppo":
        base = _qppo_base(env, rest.get("qppo_variant", "thesis"))
    ppo = dataclasses.replace(base, **{k: v for k, v in overrides.items() if k in ppo_fields})
    devices = rest.get("devices") or 1
    if devices > 1 and rest.get("algo") == "qppo":
        raise ValueError("--devices applies to PPO; Q-PPO runs on one device")
    if devices > 1 and ppo.num_envs % devices:
        raise ValueError(f"num_envs = {ppo.num_envs} does not divide over {devices} devices; choose --envs as a "
                         "multiple of --devices")
    if rest.get("fes_arm", "model") not in ("model", "mjx"):
        raise ValueError(f"fes_arm must be 'model' or 'mjx', got {rest['fes_arm']!r}")
    return RLRun(env=env, ppo=ppo, **rest)


def _qppo_base(env: str, variant: str) -> PPOConfig:
    """Q-PPO's PPO settings: Table V's (`learners.qppo.thesis_ppo`) — on the laparoscope in full, elsewhere with
    the environment's rollout sizes, budget and reward scale; the legacy variant as it ran (Table V's sizes on the
    laparoscope, the environment's PPO defaults elsewhere)."""
    if variant == "legacy":
        return qppo_legacy_config().ppo if env in LAP_ENVS else ppo_defaults(env, "legacy")
    if env in LAP_ENVS:
        return thesis_ppo()
    d = DEFAULTS[env]
    return thesis_ppo(num_envs=d.num_envs, num_steps=d.num_steps, total_timesteps=d.total_timesteps,
                      num_minibatches=d.num_minibatches, reward_scale=d.reward_scale)


def qppo_config(run: RLRun) -> QPPOConfig:
    """The Q-PPO config of `run` (its variant, with `run.ppo`)."""
    base = QPPOConfig() if run.qppo_variant == "thesis" else qppo_legacy_config()
    return dataclasses.replace(base, ppo=run.ppo)


def build_env(run: RLRun, log: Callable[[str], None]):
    """(training env, evaluation env, report) for `run`."""
    if run.env in ("cartpole", "mountaincar"):
        env = make(run.env)
        return env, env, {}
    if run.env in LAP_ENVS:
        env = LapReach(variant="thesis" if run.env == "lap_reach" else "shaped")
        return env, env, {}
    if run.env in CAR_ENVS:
        env = make(run.env)
        return env, env, {}
    real = FesReach(init_noise_deg=2.0)
    if run.fes_arm == "mjx":
        return FesReach(), real, {"training_arm": "mjx fes_elbow"}
    from tasks.rl.fes_arm_model import fit_arm_model, held_out_sequences, open_loop_error

    log("acquiring 20 min of ramps on the MJX arm and fitting the 9-unit arm model ...")
    model, rep = fit_arm_model(jax.random.PRNGKey(run.seed + 1000))
    pw = held_out_sequences(jax.random.PRNGKey(run.seed + 2000), 32, steps=60, dt=real.robot.dt)
    rep["open_loop"] = {k: v for k, v in open_loop_error(model, real.robot, pw).items() if k.endswith("_mean")}
    rep["open_loop"]["sequences"] = "32 held-out piecewise-constant stimulation sequences of 60 steps from 120°"
    log(f"arm model: {rep['n_samples']} samples, one-step validation RMSE {rep['val_rmse_deg']:.3f}° "
        f"(φ), {rep['val_rmse_deg_s']:.2f}°/s (φ̇); open-loop RMSE over 3 s {rep['open_loop']['rmse_deg_mean']:.1f}°")
    return FesReach(arm_model=model), real, {"training_arm": "learned arm model", "arm_model": rep}


def evaluate(run: RLRun, env, policy, key) -> dict:
    """The study's evaluation of `policy` on `env` (see the module docstring)."""
    if run.env in ("cartpole", "mountaincar"):
        rets, lens = jax.jit(lambda k: episode_returns(env, policy, k, env.max_steps))(jax.random.split(key, 10))
        return {"greedy_return_mean": float(rets.mean()), "greedy_return_sd": float(rets.std()),
                "returns": np.asarray(rets).tolist()}
    if run.env == "car_nav":
        return evaluate_car(env, policy, key)
    if run.env == "car_nav_shaped":
        def drive(k):
            def body(s, _):
                s = env.step(s, policy(s.obs))
                return s, (s.info["reached"], s.info["collisions"])

            _, (reached, coll) = jax.lax.scan(body, env.reset(k), None, length=env.episode_steps)
            first = jnp.argmax(reached > 0)
            ok = reached.max() > 0
            return ok, jnp.where(ok, coll[first], coll[-1]), jnp.where(ok, first + 1, env.episode_steps)

        ok, coll, steps = (np.asarray(x) for x in jax.jit(jax.vmap(drive))(jax.random.split(key, 20)))
        return {"success_rate": float(ok.mean()), "episodes": 20,
                "collision_steps_per_episode": float(coll.mean()),
                "episodes_without_collision": int(np.sum(coll == 0)),
                "mean_steps_to_reach": float(steps[ok].mean()) if ok.any() else None}
    if run.env in LAP_ENVS:
        def trial(k, region):
            s = env.reset_in_region(k, region)

            def body(c, _):
                s, reached, steps = c
                s = env.step(s, policy(s.obs))
                return (s, jnp.maximum(reached, s.info["reached"]), steps + (1 - reached)), None

            zero = jnp.zeros((), jnp.float32)
            (s, reached, steps), _ = jax.lax.scan(body, (s, zero, zero), None, length=env.episode_steps)
            return reached, steps, s.info["distance"], s.info["reached"]

        keys = jax.random.split(key, 10)
        out = {}
        f = jax.jit(jax.vmap(trial, in_axes=(0, None)))
        for r, name in enumerate(env.regions):
            reached, steps, final_d, final_in = f(keys, r)
            out[name] = {"successes": int(np.sum(reached)), "trials": 10,
                         "mean_steps_to_reach": float(np.mean(np.asarray(steps)[np.asarray(reached) > 0]))
                         if np.any(reached) else None}
            if env.variant == "thesis":  # the episode runs on after a reach: where the tip is at its end
                out[name].update(in_target_at_end=int(np.sum(final_in)),
                                 mean_final_distance_mm=float(1000 * np.mean(final_d)))
        out["success_rate"] = sum(v["successes"] for v in out.values()) / (10 * len(env.regions))
        return out
    # FES: Table 1 and the spasm test on the real (MJX) arm; the same policy on a second subject's arm
    other = FesReach(init_noise_deg=2.0, robot=FesElbow(second_subject()))
    second = {k: v for k, v in evaluate_study(other, policy, key).items() if k != "trajectories"}
    return {**evaluate_study(env, policy, key), "second_subject": second}


def evaluate_car(env, policy, key, episodes: int = 20) -> dict:
    """The thesis's car (`car_nav`): `episodes` episodes, each until its first `done`; success = the target
    reached before the episode ended; collision steps (level ≥ 1) over the episode; how it ended."""
    def drive(k):
        def body(c, _):
            s, alive, reached, coll, first = c
            s = env.step(s, policy(s.obs))
            hit = alive * s.info["reached"] * (1 - reached)
            first = jnp.where(hit > 0, s.info["step_count"], first)
            reached = jnp.maximum(reached, alive * s.info["reached"])
            coll = coll + alive * (s.info["collision_level"] > 0)
            ends = alive * s.done
            c = (s, alive * (1 - s.done), reached, coll, first)
            return c, (ends * s.info["out_of_bounds"], ends * s.info["critical"])

        zero = jnp.zeros((), jnp.float32)
        (_, _, reached, coll, first), (out, crit) = jax.lax.scan(
            body, (env.reset(k), jnp.ones(()), zero, zero, jnp.zeros((), jnp.int32)), None,
            length=env.episode_steps)
        return reached, coll, first, out.sum(), crit.sum()

    reached, coll, first, out, crit = (np.asarray(x) for x in
                                       jax.jit(jax.vmap(drive))(jax.random.split(key, episodes)))
    ok = reached > 0
    return {"success_rate": float(ok.mean()), "episodes": episodes,
            "collision_steps_per_episode": float(coll.mean()), "episodes_without_collision": int(np.sum(coll == 0)),
            "mean_steps_to_reach": float(first[ok].mean()) if ok.any() else None,
            "ended_out_of_bounds": int(np.sum(out > 0)), "ended_critical_collision": int(np.sum(crit > 0))}


@dataclasses.dataclass(frozen=True)
class RLJob:
    """`exolab rl`: train PPO or Q-PPO on one environment and evaluate it the way its study did."""

    # the environment; lap_reach / car_nav as the thesis defines them, *_shaped the earlier variants
    env: Literal["cartpole", "mountaincar", "fes", "lap_reach", "lap_reach_shaped", "car_nav",
                 "car_nav_shaped"] = "cartpole"
    algo: Literal["ppo", "qppo"] = "ppo"  # PPO, or the thesis's Q-PPO
    steps: int | None = None  # total environment steps (None: the environment's, DEFAULTS)
    envs: int | None = None  # parallel environments (None: the environment's, DEFAULTS)
    fes_arm: Literal["model", "mjx"] = "model"  # fes: train on the study's learned arm model or the MJX arm itself
    seed: int = 0  # PRNG seed (the first seed, with --seeds)
    # train seeds seed, seed + 1, ... each into <out>/seed<s> (a rerun resumes each) and write seeds.md and
    # seeds.json: every evaluation metric as mean ± SD over the seeds, and per seed
    seeds: int = 1
    devices: int | None = None  # PPO: split the environments over this many devices (envs must divide)
    qppo_variant: Literal["thesis", "legacy"] = "thesis"  # Q-PPO: Table V's method, or the earlier variant
    # PPO's algorithm: current (Brax-matching, docs/ppo_vs_brax.md) or legacy (the earlier behaviour); None: the
    # environment's default (`exolab.rl.DEFAULT_VARIANT`)
    ppo_variant: Literal["current", "legacy"] | None = None


def run(job: RLJob, out, progress: Progress | None = None, *, log: Callable[[str], None] = print) -> dict:
    """`run_config` of the environment's default run with the job's settings; with `job.seeds` > 1 one run per
    seed and their summary (`seed_summary`)."""
    if job.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {job.seeds}")
    overrides = {k: v for k, v in (("total_timesteps", job.steps), ("num_envs", job.envs), ("devices", job.devices))
                 if v is not None}
    cfgs = [config_for(job.env, seed=job.seed + i, fes_arm=job.fes_arm, algo=job.algo,
                       qppo_variant=job.qppo_variant, ppo_variant=job.ppo_variant, **overrides)
            for i in range(job.seeds)]
    cfgs[0].ppo.validate()
    if job.seeds == 1:
        return run_config(cfgs[0], out, progress, log=log)
    out = pathlib.Path(out)
    runs = {}
    for cfg in cfgs:
        log(f"seed {cfg.seed} ({cfg.seed - job.seed + 1} of {job.seeds})")
        runs[cfg.seed] = run_config(cfg, out / f"seed{cfg.seed}", progress, log=log)
    summary = seed_summary(runs)
    export.atomic_write(out / "seeds.json", (json.dumps(export.jsonable(summary), indent=1) + "\n").encode())
    text = format_seed_summary(summary, runs[cfgs[0].seed])
    export.atomic_write(out / "seeds.md", (text + "\n").encode())
    log(text)
    return summary


def _scalars(d: dict, prefix: str = "") -> dict[str, float]:
    """The numeric leaves of an evaluation, '/'-joined paths; a {"mean": m, ...} statistic becomes its mean;
    lists (per-episode values, trajectories) are left out."""
    out = {}
    for k, v in d.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            if "mean" in v and not isinstance(v["mean"], dict):
                if v["mean"] is not None:
                    out[path] = float(v["mean"])
            else:
                out.update(_scalars(v, path + "/"))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[path] = float(v)
    return out


def seed_summary(runs: dict[int, dict]) -> dict:
    """Every evaluation metric (`_scalars`) and the training wall time over the seeds of `runs` ({seed: results}):
    {"seeds": [...], "metrics": {path: {"mean", "sd", "per_seed", "n"}}}, SD as numpy's std with ddof=1; a metric
    missing for a seed (e.g. no settled repetition) counts over the seeds that have it."""
    seeds = sorted(runs)
    per = {s: {**_scalars(runs[s]["evaluation"]), "train_wall_s": float(runs[s]["train_wall_s"])} for s in seeds}
    names = list(dict.fromkeys(k for s in seeds for k in per[s]))
    metrics = {}
    for n in names:
        vals = [per[s].get(n) for s in seeds]
        v = np.asarray([x for x in vals if x is not None], float)
        metrics[n] = {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else None,
                      "per_seed": vals, "n": int(v.size)}
    return {"seeds": seeds, "metrics": metrics}


def _algo_label(r: dict) -> str:
    """"PPO (legacy)", "PPO (current)" or "Q-PPO" for a run's results."""
    return {"ppo": "PPO", "qppo": "Q-PPO"}[r["algo"]] + (f" ({r['ppo_variant']})" if r.get("ppo_variant") else "")


def format_seed_summary(summary: dict, first: dict) -> str:
    algo = _algo_label(first)
    seeds = summary["seeds"]
    lines = [f"# {algo} on {first['env']}: {len(seeds)} seeds ({seeds[0]}–{seeds[-1]}), {first['env_steps']:,} "
             "env-steps each", "",
             "Each seed its own initialisation and environment draws; the evaluation is the study's (`exolab rl`), "
             "on episodes no training step saw. Mean ± SD (ddof 1) over seeds.", "",
             "| metric | mean ± SD | " + " | ".join(f"seed {s}" for s in seeds) + " |",
             "|---|---|" + "---|" * len(seeds)]
    for n, m in summary["metrics"].items():
        sd = "" if m["sd"] is None else f" ± {m['sd']:.3g}"
        cells = " | ".join("—" if x is None else f"{x:.4g}" for x in m["per_seed"])
        lines.append(f"| {n} | {m['mean']:.4g}{sd} | {cells} |")
    return "\n".join(lines)


def run_config(cfg: RLRun, out, progress: Progress | None = None, *, log: Callable[[str], None] = print) -> dict:
    """Train, evaluate, plot and export into `out`; resumes a killed training from `out/checkpoints`."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(cfg.seed)
    train_env, eval_env, report = build_env(cfg, log)
    if cfg.algo == "qppo":
        learner = qppo.make_train(qppo_config(cfg), train_env)
        ppo = learner.ppo
    else:
        learner = ppo = make_train(cfg.ppo, train_env)
    description = {"env": cfg.env, "algo": cfg.algo, "fes_arm": cfg.fes_arm, "seed": cfg.seed,
                   "ppo": export.jsonable(dataclasses.asdict(cfg.ppo))}
    if cfg.algo == "qppo":
        description["qppo"] = export.jsonable({k: v for k, v in dataclasses.asdict(qppo_config(cfg)).items()
                                               if k != "ppo"})
    ck = Checkpointer(out / "checkpoints", every=max(1, cfg.ppo.num_updates // 10))
    bar = progress(cfg.algo, cfg.ppo.num_updates * cfg.ppo.batch_size, "env-step") if progress else None
    on_steps = (lambda n, r: bar.update(n, f"return {r['episode_return']:.2f}")) if bar else None
    t0 = time.perf_counter()
    mesh = None
    if cfg.devices and cfg.devices > 1:
        from learners.sharding import device_mesh

        mesh = device_mesh(cfg.devices)
        log(f"environments split over {cfg.devices} devices ({jax.devices()[0].device_kind})")
    ts, history = learner.run(key, chunk=max(1, cfg.ppo.num_updates // 50), checkpointer=ck,
                              description=description, progress_fn=on_steps, mesh=mesh)
    ts = ts.base if cfg.algo == "qppo" else ts
    train_s = time.perf_counter() - t0
    if bar:
        bar.close()
    ck.close()
    policy = make_inference_fn(ppo)(ts.params, ts.obs_stats)
    log("evaluating ...")
    results = {"env": cfg.env, "algo": cfg.algo, "ppo_variant": cfg.ppo_variant if cfg.algo == "ppo" else None,
               "description": description, "train_wall_s": train_s,
               "env_steps": cfg.ppo.num_updates * cfg.ppo.batch_size, **report,
               "evaluation": evaluate(cfg, eval_env, policy, jax.random.PRNGKey(cfg.seed + 1)),
               "history": history}
    obs = np.zeros((eval_env.observation_size,), np.float32)
    export.save(out / "policy", policy, obs,
                {"env": cfg.env, "observation_size": eval_env.observation_size,
                 "action": "index" if ppo.discrete else "[-1, 1] per dimension", "network": description})
    from exolab.rl_plots import plot_results

    results["plots"] = [str(p) for p in plot_results(results, out)]
    export.atomic_write(out / "results.json", (json.dumps(export.jsonable(results), indent=1) + "\n").encode())
    summary = format_summary(results)
    export.atomic_write(out / "summary.md", (summary + "\n").encode())
    log(summary)
    return results


def _steps(x) -> str:
    return "—" if x is None else f"{x:.1f}"


def _pm(stat: dict) -> str:
    return "—" if stat["mean"] is None else f"{stat['mean']:.2f} ± {stat['sd']:.2f}"


def format_summary(r: dict) -> str:
    ev = r["evaluation"]
    algo = _algo_label(r)
    lines = [f"# {algo} on {r['env']}: {r['env_steps']:,} env-steps in {r['train_wall_s']:.0f} s", ""]
    if "greedy_return_mean" in ev:
        lines.append(f"greedy return over 10 episodes: {ev['greedy_return_mean']:.1f} ± {ev['greedy_return_sd']:.1f}")
    elif "collision_steps_per_episode" in ev:
        lines.append(f"{ev['success_rate']:.0%} of {ev['episodes']} episodes reached the target; "
                     f"{ev['episodes_without_collision']} without a collision; "
                     f"{ev['collision_steps_per_episode']:.1f} steps in contact per episode")
        if "ended_critical_collision" in ev:
            lines.append(f"ended early: {ev['ended_out_of_bounds']} out of the arena, "
                         f"{ev['ended_critical_collision']} by a critical collision")
    elif "success_rate" in ev:
        rows = {k: v for k, v in ev.items() if isinstance(v, dict)}
        if any("in_target_at_end" in v for v in rows.values()):
            lines += ["| region | successes / 10 | mean steps to reach | in the target at the end / 10 | "
                      "final distance mm |", "|---|---|---|---|---|"]
            lines += [f"| {k} | {v['successes']} | {_steps(v['mean_steps_to_reach'])} | {v['in_target_at_end']} | "
                      f"{v['mean_final_distance_mm']:.1f} |" for k, v in rows.items()]
        else:
            lines += ["| region | successes / 10 | mean steps to reach |", "|---|---|---|"]
            lines += [f"| {k} | {v['successes']} | {_steps(v['mean_steps_to_reach'])} |" for k, v in rows.items()]
        lines.append(f"\nsuccess rate {ev['success_rate']:.0%} (the thesis: 2–3 in 10)")
    else:
        lines += [f"trained on the {r['training_arm']}; evaluated on the MJX arm, 10 repetitions per target; "
                  f"settling band ±{ev['settling_band_deg']:g}°", "",
                  "| target ° | abs. error ° | settling s (settled) | smoothness | hold PW biceps / triceps µs |",
                  "|---|---|---|---|---|"]
        for tg, m in ev["table1"].items():
            st, n = m["settling_s"], len(ev["repetitions"][tg])
            hold = "—" if m["hold_biceps_us"]["mean"] is None else \
                f"{m['hold_biceps_us']['mean']:.0f} / {m['hold_triceps_us']['mean']:.0f}"
            lines.append(f"| {tg} | {_pm(m['abs_error_deg'])} | {_pm(st)} ({st['n_valid']}/{n}) | "
                         f"{_pm(m['smoothness'])} | {hold} |")
        s = ev["spasm"]
        lines.append(f"\n{s['kind']} spasm at {s['onset_s']} s while reaching {s['target_deg']:g}°: peak deviation "
                     f"{s['peak_deviation_deg']:.1f}°, angle {s['check_s']:g} s later {s['angle_2s_after_deg']:.1f}°")
        o = ev["second_subject"]["table1"] if "second_subject" in ev else {}
        if o:
            lines.append("\nsecond subject (transfer), abs. error ° / settling s (settled): " + "; ".join(
                f"{tg}: {_pm(m['abs_error_deg'])} / {_pm(m['settling_s'])} ({m['settling_s']['n_valid']})"
                for tg, m in o.items()))
        if "open_loop" in r.get("arm_model", {}):
            ol = r["arm_model"]["open_loop"]
            lines.append(f"\narm model open loop over 3 s against the MJX arm: RMSE {ol['rmse_deg_mean']:.1f}°, final "
                         f"{ol['final_deg_mean']:.1f}°, max {ol['max_deg_mean']:.1f}° (means over {ol['sequences']})")
    return "\n".join(lines)

"""`exolab horizon`: joint-angle error against prediction horizon, and the rule that fixes the default horizon.

For each horizon (time from a window's last sample to its last target) the encoder extrapolations are
scored on the unseen users' query windows of `exolab personalize`'s scenario (new users with new
movements); with `decoders`, `exolab personalize` itself runs at that horizon (MAML, its kinematics-only
twin, pooled, scratch), each horizon in its own folder, so a stopped sweep resumes.

The default horizon comes from the kinematic predictors alone, on the training users only: the shortest
horizon of `HORIZONS_MS` at which constant-velocity extrapolation's RMSE exceeds `NOISE_MULTIPLE` times
the encoders' RMS quantisation noise (one count / √12). Below it, the encoder channels alone predict
the future to within a few counts and nothing is left for EMG to add.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import numpy as np

from exolab import personalize
from exolab.progress import Progress
from learners.export import atomic_write
from learners.kinematic_baselines import score_all
from tasks import myo

HORIZONS_MS = (40, 52, 80, 120, 160, 200, 250, 300)
NOISE_MULTIPLE = 10.0
BASELINES = personalize.BASELINE_NAMES


def encoder_noise_deg(cpr: int) -> float:
    """RMS quantisation noise of an encoder of `cpr` counts per revolution, degrees."""
    return 360.0 / cpr / np.sqrt(12.0)


def kinematic_errors(ts, split, st, key, horizons_ms, tasks: str = "test", windows_per_shot: int = 32) -> dict:
    """{horizon_ms: {baseline name: RMSE (deg)}} of the encoder extrapolations on the split's `tasks` ("test" or
    "train") at each horizon; fit lengths tuned on the training tasks at that horizon."""
    pools = personalize.seeded({"test_tasks": split[f"{tasks}_tasks"], "test_shots": split[f"{tasks}_shots"]}, 1)
    norm = personalize.seeded(st, 1)
    out = {}
    for h in horizons_ms:
        horizon, stride = myo.horizon_samples(h, ts.horizon // ts.target_stride)
        r = score_all(ts.replace(horizon=horizon, target_stride=stride), pools, norm, key, list(myo.ENCODER_CHANNELS),
                      split["train_tasks"], split["train_shots"], st, k_shot=1, windows_per_shot=windows_per_shot)
        out[h] = {name: float(np.mean(r[kind]["test/after_rmse_deg"])) for kind, name in BASELINES.items()}
    return out


def default_horizon(train_errors: dict, cpr: int, multiple: float = NOISE_MULTIPLE) -> float:
    """The rule (module docstring): the shortest horizon whose constant-velocity RMSE on the training users exceeds
    `multiple` × the encoder noise; the longest horizon measured when none does."""
    limit = multiple * encoder_noise_deg(cpr)
    over = [h for h in sorted(train_errors) if train_errors[h][BASELINES["velocity"]] > limit]
    return float(over[0] if over else max(train_errors))


@dataclasses.dataclass(frozen=True)
class HorizonJob:
    """The horizon sweep: the encoder extrapolations at every horizon and, with `decoders`, the learners."""

    horizons: tuple[float, ...] = HORIZONS_MS  # prediction horizons to score, ms
    decoders: bool = False  # also train and score the learners at every horizon (one `exolab personalize` each)
    small: bool = False  # the quick simulated dataset
    seeds: int | None = None  # the learners' seeds (None: exolab personalize's)
    epochs: int | None = None  # the learners' outer epochs (None: exolab personalize's)
    eval_every: int | None = None  # epochs between the learners' test evaluations (None: exolab personalize's)

    def __post_init__(self):
        if not self.horizons or min(self.horizons) <= 0:
            raise ValueError(f"--horizons must be positive milliseconds, got {self.horizons}")


def run(job: HorizonJob, out: pathlib.Path, progress: Progress | None = None, *,
        base: personalize.PersonalizeConfig | None = None, log=print) -> dict:
    """The sweep into `out` (results.json, table.md, horizon.png); `base` is the PersonalizeConfig each horizon's
    decoder run starts from (default: `exolab personalize`'s), with the job's settings applied."""
    base = base or personalize.default_config()
    maml = {k: v for k, v in (("epochs", job.epochs), ("eval_every", job.eval_every)) if v is not None}
    base = dataclasses.replace(base, small_data=job.small or base.small_data,
                               seeds=base.seeds if job.seeds is None else job.seeds,
                               maml=dataclasses.replace(base.maml, **maml))
    horizons_ms = tuple(job.horizons)
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.PRNGKey(0)
    ts, split, meta = personalize.build_data(base, key, log=log)
    if meta["kinematic_channels"] is None:
        raise ValueError("the horizon sweep needs encoder channels in the input (synthetic data)")
    from tasks.taskset import stats

    st = stats(ts, split["train_tasks"], split["train_shots"])
    cpr = (myo.small_config() if base.small_data else myo.default_config()).encoder_cpr
    train_err = kinematic_errors(ts, split, st, key, horizons_ms, "train")
    test_err = kinematic_errors(ts, split, st, key, horizons_ms, "test")
    chosen = default_horizon(train_err, cpr)
    log(f"default-horizon rule: constant velocity on the training users exceeds {NOISE_MULTIPLE:g} × the encoder "
        f"noise ({NOISE_MULTIPLE * encoder_noise_deg(cpr):.3f} deg) first at {chosen:g} ms")
    learners = {}
    if job.decoders:
        for h in horizons_ms:
            r = personalize.run(dataclasses.replace(base, horizon_ms=float(h)), out / f"h{h:g}ms", progress, log=log)
            learners[h] = {name: float(np.mean(v["rmse_deg"])) for name, v in r["final"].items()
                           if name not in BASELINES.values()}
    results = {"horizons_ms": list(horizons_ms), "train_users_rmse_deg": train_err, "test_users_rmse_deg": test_err,
               "learners_rmse_deg": learners, "encoder_noise_deg": encoder_noise_deg(cpr),
               "noise_multiple": NOISE_MULTIPLE, "default_horizon_ms": chosen, "meta": meta,
               "seeds": base.seeds, "epochs": base.maml.epochs}
    atomic_write(out / "results.json", (json.dumps(results, indent=1) + "\n").encode())
    table = format_table(results)
    atomic_write(out / "table.md", (table + "\n").encode())
    plot(results, out / "horizon.png")
    log(table)
    return results


def format_table(r: dict) -> str:
    names = list(BASELINES.values())
    learner_names = sorted({n for v in r["learners_rmse_deg"].values() for n in v})
    head = ["horizon (ms)"] + [f"{n} (deg)" for n in names + learner_names]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for h in r["horizons_ms"]:
        e = r["test_users_rmse_deg"][h] | r["learners_rmse_deg"].get(h, {})
        rows.append(f"| {h:g} | " + " | ".join(f"{e[n]:.3f}" if n in e else "–" for n in names + learner_names) + " |")
    return "\n".join([
        f"Joint-angle RMSE (deg) on the unseen users' query windows ({r['meta']['scenario']}); "
        f"{r['seeds']} seed(s), {r['epochs']} epochs for the learners.", "", *rows, "",
        f"Default horizon by the rule (constant velocity on the training users > {r['noise_multiple']:g} × "
        f"encoder noise {r['encoder_noise_deg']:.4f} deg): **{r['default_horizon_ms']:g} ms**."])


def plot(r: dict, path: pathlib.Path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.0, 4.6))
    hs = r["horizons_ms"]
    learners = sorted({n for v in r["learners_rmse_deg"].values() for n in v})
    colours = iter(plt.get_cmap("tab20").colors)
    for name in BASELINES.values():
        ax.plot(hs, [r["test_users_rmse_deg"][h][name] for h in hs], "o--", color=next(colours), label=name)
    for name in learners:
        pts = [(h, r["learners_rmse_deg"][h][name]) for h in hs if h in r["learners_rmse_deg"]]
        style = "^:" if name.startswith("ridge") else "s-"  # the field's regressor apart from the networks
        ax.plot(*zip(*pts, strict=True), style, color=next(colours), label=name)
    ax.axhline(r["noise_multiple"] * r["encoder_noise_deg"], color="grey", lw=0.8, ls=":",
               label=f"{r['noise_multiple']:g} × encoder noise")
    ax.axvline(r["default_horizon_ms"], color="k", lw=0.8, ls="-.", label="default horizon (rule)")
    ax.set_xlabel("horizon: time to the last predicted sample (ms)")
    ax.set_ylabel("joint-angle RMSE, unseen users (deg)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

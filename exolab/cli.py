"""The `exolab` command line, generated from the jobs' config dataclasses by tyro: `exolab <command> --help`.

Each command's flags are its config's fields (nested configs flattened: `--inner-lr`, not `--maml.inner-lr`),
their help the fields' comments and their defaults the dataclass's. Tuples take one comma-separated value
(`--ways 5,8,10`; `''` for none). Jobs take `--config FILE`, a TOML or JSON file of flag values (keys are the
flag names, e.g. `seeds = 3`, `ways = [5, 8]`); flags given as well override it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib
import sys
import typing
from collections.abc import Callable
from typing import Annotated, Literal

import tyro
from tyro.constructors import ConstructorRegistry, PrimitiveConstructorSpec

from mjx_models import ALL_MODELS

USER_ERRORS = (ValueError, FileNotFoundError)

DATASET_CACHE_NOTE = ("The myoelectric dataset is simulated once, then loaded from $EXOLAB_CACHE_DIR (default "
                      "~/.cache/exolab; EXOLAB_CACHE_DIR=off simulates it every time).")


def _atomic_write_text(path: pathlib.Path, text: str) -> None:
    from learners.export import atomic_write

    atomic_write(path, text.encode())


def _out_folder(path) -> pathlib.Path:
    """`path` as the folder a command writes into (made later, by the command); a ValueError, before any work,
    where it or a folder above it exists as something other than a folder, or the nearest existing one is not
    writable."""
    path = pathlib.Path(path)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                what = "is an existing file" if p == path else f"would be inside {p}, an existing file"
                raise ValueError(f"the output folder {path} {what}; pass --out a folder to write into (new or "
                                 "existing), or move the file away")
            if not os.access(p, os.W_OK | os.X_OK):
                raise ValueError(f"the output folder {path} cannot be written: {p} is not writable by this user; "
                                 "pass --out a folder you can write to")
            break
    return path


def _reports(*errors: type[Exception]):
    """Decorate a command: the exceptions named (default USER_ERRORS) print `error: <message>` and exit with 2.

    A command's `--out`, where given, is checked first (`_out_folder`); commands whose default output folder
    depends on other options check theirs where they compute it."""
    errors = errors or USER_ERRORS

    def wrap(cmd):
        @functools.wraps(cmd)
        def run(args) -> int:
            try:
                if getattr(args, "out", None):
                    _out_folder(args.out)
                return cmd(args)
            except errors as e:
                print(f"error: {e}", file=sys.stderr)
                return 2

        return run

    return wrap


# -- how flags are read -------------------------------------------------------------------------------------
_REGISTRY = ConstructorRegistry()


@_REGISTRY.primitive_rule
def _comma_separated(info):
    """tuple[int | float | str, ...] (optionally | None) as one comma-separated value: `--ways 5,8,10`."""
    if info.type_origin is not tuple:
        return None
    args = typing.get_args(info.type)
    if len(args) != 2 or args[1] is not Ellipsis or args[0] not in (int, float, str):
        return None
    kind = args[0]

    def parse(strings: list[str]) -> tuple:
        return tuple(kind(v.strip()) for v in strings[0].split(",") if v.strip())

    return PrimitiveConstructorSpec(
        nargs=1, metavar=f"{kind.__name__.upper()},...", instance_from_str=parse,
        is_instance=lambda x: isinstance(x, tuple) and all(isinstance(v, kind) for v in x),
        str_from_instance=lambda x: [",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in x)])


def _flag_value(flag: str, argv: list[str]) -> str | None:
    """The value given to `flag` in `argv` (`--flag v` or `--flag=v`; the last one wins), else None."""
    value = None
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif a.startswith(flag + "="):
            value = a.split("=", 1)[1]
    return value


def _file_flags(path: str) -> list[str]:
    """A TOML or JSON file of flag values as command-line tokens (tables are flattened: their keys are flags)."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--config {path}: no such file")
    text = p.read_text()
    try:
        if p.suffix == ".json":
            values = json.loads(text)
        else:
            import tomllib

            values = tomllib.loads(text)
    except (ValueError, json.JSONDecodeError) as e:
        raise ValueError(f"--config {path}: not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {e}") from None

    def tokens(d: dict) -> list[str]:
        out = []
        for k, v in d.items():
            flag = "--" + k.replace("_", "-")
            if isinstance(v, dict):
                out += tokens(v)
            elif isinstance(v, bool):
                out.append(flag if v else "--no-" + flag[2:])
            elif isinstance(v, list | tuple):
                out += [flag, ",".join(str(x) for x in v)]
            else:
                out += [flag, "None" if v is None else str(v)]
        return out

    if not isinstance(values, dict):
        raise ValueError(f"--config {path}: expected a table of flag values, got {type(values).__name__}")
    return tokens(values)


_OUT_HELP = "output folder"
_CONFIG_HELP = ("a TOML or JSON file of flag values (keys are the flags' names, e.g. seeds = 3); flags given as "
                "well override it")


@dataclasses.dataclass(frozen=True)
class Command:
    """A subcommand: the config class its flags come from, the function that runs it, its help text."""

    config: type | Callable[[list[str]], type]  # the config class, or argv -> the config class (bridge)
    run: Callable  # (parsed arguments: the config's fields, out, config) -> exit code
    summary: str
    description: str
    out: str | None = None  # default output folder; None: derived from the config (the description says how)
    out_help: str = _OUT_HELP
    config_file: bool = True  # takes --config FILE
    defaults: Callable[[list[str]], object] | None = None  # argv -> the default config (a preset such as --full)

    def parse(self, name: str, argv: list[str]):
        """The parsed arguments: an instance of the config class extended by `out` (and `config`)."""
        cls = self.config if isinstance(self.config, type) else self.config(argv)
        extra = [("out", Annotated[str | None, tyro.conf.arg(help=self.out_help)], dataclasses.field(default=self.out))]
        if self.config_file:
            extra.append(("config", Annotated[str | None, tyro.conf.arg(help=_CONFIG_HELP, metavar="FILE")],
                          dataclasses.field(default=None)))
        args_cls = _extend(cls, extra)
        kw = {}
        if self.defaults is not None:
            base = self.defaults(argv)
            kw["default"] = args_cls(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)},
                                     out=self.out, **({"config": None} if self.config_file else {}))
        path = _flag_value("--config", argv) if self.config_file else None
        argv = (_file_flags(path) if path else []) + argv
        return tyro.cli(args_cls, prog=f"exolab {name}", description=self.description, args=argv,
                        config=(tyro.conf.OmitArgPrefixes,), registry=_REGISTRY, **kw)


def _extend(cls: type, fields: list, bases: tuple = ()) -> type:
    """A frozen dataclass of `cls`'s fields (and `bases`') plus `fields`, reading its help where `cls` is defined
    (tyro takes a field's help from the comments in its class's source). Its own checks are left to `job_config`,
    so that what they find is reported as `error: ...`."""
    new = dataclasses.make_dataclass(cls.__name__, fields, bases=(*bases, cls), frozen=True,
                                     namespace={"__post_init__": lambda self: None})
    new.__module__, new.__qualname__, new.__doc__ = cls.__module__, cls.__qualname__, cls.__doc__
    return new


def job_config(args, cls: type):
    """The `cls` config held by parsed arguments (their `out`/`config` and any other extra fields dropped)."""
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})


# -- the commands -------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SimulateJob:
    """`exolab simulate`: every robot with a scripted controller."""

    models: tuple[str, ...] = ()  # subset of the registry's robots (empty: all of them)
    render: bool = True  # also an offscreen rendered frame of each robot


@dataclasses.dataclass(frozen=True)
class ModelsJob:
    """`exolab models`: the registry's robots."""

    config: bool = False  # also print each default config


@_reports()
def cmd_simulate(args) -> int:
    from exolab import demos, plots
    from exolab.progress import bars
    from exolab.render import render_frames

    names = list(args.models) or list(ALL_MODELS)
    unknown = [n for n in names if n not in demos.DEMOS]
    if unknown:
        raise ValueError(f"unknown model(s) {unknown}; choose from {', '.join(ALL_MODELS)}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, files, renders = [], [], {}
    bar = bars("simulate", len(names), "model")
    for i, name in enumerate(names):
        bar.update(i, f"{name}: compiling + rolling out")
        d = demos.DEMOS[name]()
        results.append(d)
        files.append(plots.plot_demo(d, out / f"{name}.png"))
    bar.update(len(names))
    bar.close()
    if args.render:
        renders = render_frames(names, out)
    table = plots.format_table(plots.summary_rows(results))
    print(table)
    _atomic_write_text(out / "summary.txt", table + "\n")
    payload = [plots.np_summary(d) | {"render": renders.get(d.model, "skipped")} for d in results]
    _atomic_write_text(out / "summary.json", json.dumps(payload, indent=2) + "\n")
    print(f"\nplots: {', '.join(str(f) for f in files)}")
    for name, status in renders.items():
        print(f"render {name}: {status}")
    bad = [d.model for d in results if not d.finite]
    if bad:
        print(f"error: non-finite states in {bad}", file=sys.stderr)
        return 1
    return 0


def cmd_models(args) -> int:
    from mjx_models import get_default_config, load

    for name in ALL_MODELS:
        robot = load(name)
        print(f"{name}: obs {robot.observation_size}, action {robot.action_size}, ctrl_dt {robot.dt} s, "
              f"{robot.n_substeps} substeps, sensors {', '.join(robot.sensor_names)}")
        if args.config:
            for f in dataclasses.fields(get_default_config(name)):
                print(f"    {f.name} = {getattr(robot.config, f.name)!r}")
    return 0


def _job(module: str, cls: str, after: Callable | None = None, out: Callable | None = None):
    """A command running `exolab.<module>.run(cfg, out, bars)` on the parsed `cls` config; `out(cfg)` gives the
    output folder where --out is not given, `after(summary, out)` prints what the job produced."""

    @_reports()
    def command(args) -> int:
        import importlib

        from exolab.progress import bars

        mod = importlib.import_module(f"exolab.{module}")
        cfg = job_config(args, getattr(mod, cls))
        folder = _out_folder(args.out or out(cfg))
        summary = mod.run(cfg, folder, bars)
        return after(summary, folder) if after else 0

    return command


def _print_file(name: str):
    def after(summary, out: pathlib.Path) -> int:
        print((out / name).read_text())
        return 0

    return after


def _gait_after(summary, out: pathlib.Path) -> int:
    print((out / "results.md").read_text())
    if "stim_demo" in summary:
        d = summary["stim_demo"]
        print(f"stimulation demo on {d['recording']}: {d['commands']} commands to nodes 1/2 over TCP, "
              f"{d['pulses']} pulses at 50 Hz, matches the schedule: {d['matches_schedule']}")
    print(f"wrote {out} in {summary['wall_s']:.0f} s")
    return 0


def _bridge_config(argv: list[str]) -> type:
    """The bridge's arguments: the chosen experiment's config (`--experiment`) and the devices."""
    from exolab import bridge_personalize, bridge_sim

    experiment = _flag_value("--experiment", argv) or "personalize"
    job = {"personalize": bridge_personalize.OnlineJob, "tracking": bridge_sim.SimRig}.get(experiment)
    if job is None:
        raise ValueError(f"--experiment must be personalize or tracking, got {experiment!r}")
    help_ = ("personalize: the study's online personalisation; tracking: the PD + gravity law alone through the "
             "bridge against pure simulation (--sim); `--experiment tracking --help` lists its options")
    experiment_field = ("experiment", Annotated[Literal["personalize", "tracking"], tyro.conf.arg(help=help_)],
                        dataclasses.field(default="personalize"))
    return _extend(job, [experiment_field], bases=(bridge_personalize.Devices,))


@_reports(*USER_ERRORS, TimeoutError, ConnectionError)
def cmd_bridge(args) -> int:
    from exolab import bridge_personalize as BP
    from exolab import bridge_sim
    from exolab.progress import bars

    ports = job_config(args, BP.Devices).ports()
    if args.experiment == "tracking":
        if ports is not None:
            raise ValueError("--experiment tracking compares the bridge with pure simulation: --sim only")
        rig = job_config(args, bridge_sim.SimRig)
        out = _out_folder(args.out or "runs/bridge_sim")
        s = bridge_sim.run(rig, out)
        fmt = lambda v: " / ".join(f"{x:.1f}" for x in v)  # noqa: E731
        print(f"exo3 through the bridge ({rig.rate_hz:g} Hz loop, pty links, {s['ticks']} ticks, tick period "
              f"{s['tick_period_ms']['mean']:.2f} ± {s['tick_period_ms']['sd']:.2f} ms)")
        print(f"tracking RMSE (deg, shoulder flexion / abduction / elbow): bridge {fmt(s['hil_rmse_deg'])}; "
              f"pure simulation {fmt(s['sim_rmse_deg'])}")
        for d, v in s["sim_rmse_deg_with_extra_delay_ms"].items():
            print(f"  pure simulation with {d} ms more actuation delay: {fmt(v)}")
        print(f"encoder frames {s['encoder_frames']} (lost {s['encoder_frames_lost']}), acknowledgements "
              f"{s['acks']}, plant steps skipped {s['plant_steps_skipped']}; wrote {out}")
        return 0
    job = job_config(args, BP.OnlineJob)
    out = _out_folder(args.out or "runs/bridge_personalize")
    s = BP.run(job, out, bars, ports=ports)
    print(BP.format_table(s))
    print(f"wrote {out}: summary.md, summary.json, repetitions.csv, loop.jsonl, session.png, figure6.png"
          + ("" if s["stopped"] == "done" else f"\nthe loop {s['stopped']}"))
    return 0 if s["stopped"] == "done" else 1


def _personalize_defaults(argv: list[str]):
    from exolab import personalize

    return personalize.default_config(full="--full" in argv)


def _config(module: str, cls: str) -> Callable[[list[str]], type]:
    def load(argv: list[str]) -> type:
        import importlib

        return getattr(importlib.import_module(f"exolab.{module}"), cls)

    return load


COMMANDS: dict[str, Command] = {
    "personalize": Command(
        _config("personalize", "PersonalizeConfig"), _job("personalize", "PersonalizeConfig"),
        "the main job: meta-train a myoelectric decoder (MAML), personalise it to unseen users",
        "Meta-train the attention CNN-LSTM by MAML on 6 simulated users, personalise it to the 2 unseen users' new "
        "(loaded) movements from one repetition with 2 gradient steps, and compare with a pooled standalone model, "
        "pooled+fine-tuned, and training from scratch. Writes results.json, summary.md, curves.png, "
        "prediction.png, orbax checkpoints (a rerun resumes) and an exported decoder to --out. `--full --help` "
        "shows the study-scale defaults. " + DATASET_CACHE_NOTE,
        out="runs/personalize", defaults=_personalize_defaults),
    "horizon": Command(
        _config("horizon", "HorizonJob"), _job("horizon", "HorizonJob"),
        "joint-angle error against prediction horizon for the baselines (and the decoders), unseen users",
        "Score the encoder extrapolations (hold, constant velocity, constant acceleration) at each horizon on the "
        "unseen users of `exolab personalize`'s scenario, apply the default-horizon rule on the training users, "
        "and with --decoders run `exolab personalize` at every horizon (one folder each, a rerun resumes). Writes "
        "results.json, table.md and horizon.png to --out. " + DATASET_CACHE_NOTE, out="runs/horizon"),
    "sweep": Command(
        _config("sweep", "SweepJob"), _job("sweep", "SweepJob", after=_print_file("table.md")),
        "the study's Table I grid: decoders × N-way × K-shot × seeds, resumable",
        "Meta-train every (decoder, N-way, K-shot) configuration by MAML with --seeds random restarts (one vmapped "
        "program per configuration, or per group with --group) and write results.csv, table.md, heatmap.png and "
        "curves/*.png to --out. A rerun skips configurations already done; one that cannot run is N/A. "
        + DATASET_CACHE_NOTE, out="runs/sweep"),
    "scenarios": Command(
        _config("scenarios", "ScenariosJob"), _job("scenarios", "ScenariosJob"),
        "the four adaptation scenarios: MAML vs the standalone model over seeds (the study's Fig. 5)",
        "For each adaptation scenario, meta-train by MAML and train the standalone model with --seeds seeds (each "
        "its own split and initialisation, one vmapped program) and write fig5.png, table.md (final loss mean ± "
        "SD, paired t-test, failures above loss 2) and results.json to --out. Each learner checkpoints at every "
        "evaluation and each finished scenario is kept, so a stopped run rerun with the same settings resumes "
        "where it stopped. " + DATASET_CACHE_NOTE, out="runs/scenarios"),
    "rl": Command(
        _config("rl", "RLJob"), _job("rl", "RLJob", out=lambda cfg: f"runs/rl_{cfg.env}"),
        "train PPO or Q-PPO on an environment and evaluate it the way its study did",
        "Train PPO or Q-PPO (one jitted program per chunk of iterations, a progress bar over environment steps, "
        "orbax checkpoints: a rerun resumes) on --env and evaluate: greedy return (cartpole, mountaincar), the "
        "FES study's Table 1 and spasm test on the MJX arm (fes), success rate per target region (lap_reach: the "
        "thesis's environment, lap_reach_shaped: the earlier shaped variant), success and collisions (car_nav: the "
        "thesis's appendix B, car_nav_shaped: the earlier variant). Writes results.json, summary.md, plots and "
        "the exported policy to --out.", out_help="output folder (None: runs/rl_<env>)"),
    "tune": Command(
        _config("tune", "TuneJob"), _job("tune", "TuneJob", out=lambda cfg: f"runs/tune_{cfg.robot}"),
        "tune controller parameters by gradient descent through the MJX simulator",
        "Gradient-based controller tuning through the simulator (forward-mode gradients of whole rollouts, "
        "vmapped over conditions, a stability guard that rejects diverging steps). elbow1: admittance M, D and "
        "the inverse-dynamics feed-forward gain for transparency, per payload and as functions of the payload "
        "mass, then the document's test (control off / hand-tuned / tuned × 0 / 1.1 kg, 10 flexion-extensions). "
        "exo3: PD gains per joint across simulated users for the study's step-response criteria (≤ 5 % "
        "overshoot, ≤ 300 ms settling) against Kp = 32, Kd = 4.5. Writes results.json, summary.md, "
        "loss_history.png and a before/after plot to --out.", out_help="output folder (None: runs/tune_<robot>)"),
    "bci": Command(
        _config("bci", "BCIJob"), _job("bci", "BCIJob"),
        "EEG motor imagery: three decoders within- and cross-subject, then the EEG-driven robot demo",
        "Motor-imagery decoding on BCI Competition IV 2a or PhysioNet EEGMMIDB (--data) or the embedded synthetic "
        "generator: the field's baselines (CSP + LDA, tangent space + logistic regression, permutation chance), "
        "then EEGNetv4, ASTGCN and the study's CNN-LSTM, trained with Adam/RAdam under cosine annealing with "
        "best-on-validation parameters, evaluated within-subject (train T, test E) and leave-one-subject-out; "
        "accuracy, macro F1, Cohen's kappa, confusion matrices, McNemar's test between decoders and between "
        "optimiser/lr settings. Then the demo: decoded windows become commands (left hand: turn left, right "
        "hand: turn right, feet: forward 0.5 m, tongue: stop) sent as cmd_vel twists over loopback to the MJX "
        "diffdrive. Writes results.csv, results.md, mcnemar.md, summary.json and plots to --out; a rerun resumes "
        "from its checkpoints.", out="runs/bci"),
    "gait": Command(
        _config("gait", "GaitJob"), _job("gait", "GaitJob", after=_gait_after),
        "gait-phase detection for the wearable stimulator: LSTM on synthetic and real walks, heel strikes",
        "The thesis's gait-phase LSTM (54 units over a 40-sample window of 8 features: both legs' 3-axis "
        "acceleration and magnitudes, rescaled to [-1, 1]; Adam 1e-3, batch 40, 80/20 split, learning rate "
        "divided by 5 on a validation plateau down to 1e-4). Trains on synthetic walks (with U-turns, irregular "
        "steps, shuffling and freezing) and, with --data, on gaitmap's two-foot walk and mobgap's lower-back "
        "recordings; tests across recordings and subjects; scores accuracy and heel-strike detection "
        "(precision/recall/F1 within ±50 ms, delays); streams the decisions to two simulated stimulator nodes "
        "over TCP. Writes results.csv, results.md, summary.json and plots to --out.", out="runs/gait"),
    "bridge": Command(
        _bridge_config, cmd_bridge,
        "the hardware bridge: the study's online personalisation on a simulated rig (--sim) or a real one",
        "Runs bridge.loop.ControlLoop (framed serial links to the actuator and encoder boards, the Trigno EMG/IMU "
        "stream, safety layer, watchdog, fsync'ed log) with the myoelectric decoder in the loop. --experiment "
        "personalize (default): meta-train the decoder on 6 simulated users (checkpoints in --out are reused), "
        "then a new user does task 1 (follow a displayed reach, hand within a 2 cm band) and task 2 (lift 2 kg "
        "onto a shoulder-level surface); the first repetition is the support set, 2 gradient steps run beside the "
        "loop and the new parameters are swapped in without stopping it; both tasks again. Reports the study's "
        "Figure 6: RMS EMG, RMS torque, trajectory MSE and failures, before vs after. With --sim the user is "
        "simulated (MJX exo3 + the dataset's EMG model) in a device process behind ptys and TCP; with "
        "--port/--encoders/--emg the same host side talks to the real rig and prints the task cues. --experiment "
        "tracking: the PD + gravity law alone through the bridge vs pure simulation (--sim).",
        out_help="output folder (None: runs/bridge_personalize, or runs/bridge_sim for tracking)"),
    "simulate": Command(
        SimulateJob, cmd_simulate, "simulate every robot with a scripted controller, print a summary table, "
        "write plots",
        "Simulate every robot (batched over users/payloads/episodes, one jitted scan each), print a summary table "
        f"and write one PNG of each rollout (plus a rendered frame where offscreen rendering works) to --out. "
        f"Robots: {', '.join(ALL_MODELS)}.", out="runs/simulate", config_file=False),
    "models": Command(
        ModelsJob, cmd_models, "list the robots with their sizes and sensors",
        "List every robot of the registry: observation/action sizes, control period, sensors.", config_file=False,
        out_help="unused"),
}


def _overview() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: exolab <command> [--help] [OPTIONS]", "",
             "exolab: differentiable simulation and meta-learning for personalised assistive robotics.", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {c.summary}" for name, c in COMMANDS.items()]
    lines += ["", "`exolab <command> --help` lists a command's options, their defaults and what they mean."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_overview(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"usage: exolab <command> [--help]\nerror: unknown command {name!r}; choose from "
              f"{', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    command = COMMANDS[name]
    try:
        args = command.parse(name, rest)
    except SystemExit as e:  # --help, or a flag tyro could not read (it said why)
        return int(e.code or 0)
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return command.run(args)


if __name__ == "__main__":
    raise SystemExit(main())

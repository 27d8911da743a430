"""The `exolab` command line: `exolab <subcommand> --help` describes each."""

from __future__ import annotations

import argparse
import functools
import json
import os
import pathlib
import sys

from mjx_models import ALL_MODELS


def _atomic_write_text(path: pathlib.Path, text: str) -> None:
    from learners.export import atomic_write

    atomic_write(path, text.encode())


USER_ERRORS = (ValueError, FileNotFoundError)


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
        def run(args: argparse.Namespace) -> int:
            try:
                if getattr(args, "out", None):
                    _out_folder(args.out)
                return cmd(args)
            except errors as e:
                print(f"error: {e}", file=sys.stderr)
                return 2

        return run

    return wrap


@_reports()
def cmd_simulate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from exolab import demos, plots
    from exolab.render import render_frames

    names = args.models.split(",") if args.models else list(ALL_MODELS)
    unknown = [n for n in names if n not in demos.DEMOS]
    if unknown:
        print(f"error: unknown model(s) {unknown}; choose from {', '.join(ALL_MODELS)}", file=sys.stderr)
        return 2
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, files, renders = [], [], {}
    for name in (bar := tqdm(names, desc="simulate", unit="model", file=sys.stderr)):
        bar.set_postfix_str(f"{name}: compiling + rolling out")
        d = demos.DEMOS[name]()
        results.append(d)
        files.append(plots.plot_demo(d, out / f"{name}.png"))
    if not args.no_render:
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


def cmd_models(args: argparse.Namespace) -> int:
    import dataclasses

    from mjx_models import get_default_config, load

    for name in ALL_MODELS:
        robot = load(name)
        print(f"{name}: obs {robot.observation_size}, action {robot.action_size}, ctrl_dt {robot.dt} s, "
              f"{robot.n_substeps} substeps, sensors {', '.join(robot.sensor_names)}")
        if args.config:
            for f in dataclasses.fields(get_default_config(name)):
                print(f"    {f.name} = {getattr(robot.config, f.name)!r}")
    return 0


class _Bar:
    """tqdm bar over outer epochs showing the latest test losses."""

    def __init__(self, name: str, total: int):
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=name, unit="epoch", file=sys.stderr, dynamic_ncols=True)

    def update(self, epoch: int, record) -> None:
        self._bar.update(epoch - self._bar.n)
        if record is not None and "test/before" in record:
            import numpy as np

            self._bar.set_postfix_str(f"test MSE before {np.mean(record['test/before']):.3g} "
                                      f"after {np.mean(record['test/after']):.3g}")

    def close(self) -> None:
        self._bar.close()


@_reports()
def cmd_personalize(args: argparse.Namespace) -> int:
    import dataclasses

    from exolab import personalize

    cfg = personalize.default_config(full=args.full, data=args.data)
    decoder = personalize.DECODER_ALIASES.get(args.decoder, args.decoder)
    from learners.networks.decoders import DECODERS

    if decoder not in DECODERS:
        raise ValueError(f"unknown --decoder {args.decoder!r}; choose from {', '.join(DECODERS)} "
                         f"(or the aliases {', '.join(personalize.DECODER_ALIASES)})")
    overrides = {k: getattr(args, k) for k in MAML_FLAGS if getattr(args, k) is not None}
    if args.multi_step_loss:
        overrides["multi_step_loss"] = True
    maml = dataclasses.replace(cfg.maml, **overrides)
    cfg = dataclasses.replace(cfg, decoder=decoder, maml=maml,
                              seeds=args.seeds if args.seeds is not None else cfg.seeds, devices=args.devices,
                              horizon_ms=args.horizon_ms, prior=args.prior, data_dir=args.data_dir,
                              test_subjects=tuple(args.test_subjects) if args.test_subjects else None,
                              calibrate=not args.no_calibration)
    if (args.data_dir or args.test_subjects or args.no_calibration) and cfg.data != "ninapro":
        raise ValueError("--data-dir, --test-subjects and --no-calibration apply to --data ninapro")
    if cfg.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {cfg.seeds}")
    if cfg.horizon_ms is not None and not cfg.horizon_ms > 0:
        raise ValueError(f"--horizon-ms must be > 0, got {cfg.horizon_ms}")
    personalize.run(cfg, pathlib.Path(args.out), progress_factory=_Bar)
    return 0


# MAMLConfig fields that `exolab personalize` takes as flags (--inner-lr-mode etc.; docs/s1_personalisation.md)
MAML_FLAGS = ("epochs", "eval_every", "inner_optimizer", "inner_lr", "inner_steps", "inner_lr_mode", "rates_outer_lr",
              "msl_epochs", "first_order_until", "adapt_only", "outer_clip", "outer_lr")


def _maml_flags(p: argparse.ArgumentParser) -> None:
    from learners.maml import ADAPT_ONLY, INNER_LR_MODES

    g = p.add_argument_group("MAML's adaptation (defaults: the study's — 2 SGD steps at 3e-4, outer Adam 0.01)")
    g.add_argument("--inner-optimizer", choices=("sgd", "adam"))
    g.add_argument("--inner-lr", type=float, help="inner learning rate (the start of learned ones)")
    g.add_argument("--inner-steps", type=int)
    g.add_argument("--inner-lr-mode", choices=INNER_LR_MODES, help="fixed; per_param: learned per parameter "
                   "(Meta-SGD); per_layer_step: learned per layer and step (MAML++'s LSLR)")
    g.add_argument("--rates-outer-lr", type=float, help="outer Adam rate of the learned inner rates' logarithms")
    g.add_argument("--multi-step-loss", action="store_true", help="MAML++'s multi-step query loss, annealed")
    g.add_argument("--msl-epochs", type=int, help="epochs over which the multi-step loss anneals to the last step")
    g.add_argument("--first-order-until", type=int, help="first-order meta-gradient for this many epochs, then "
                   "second order (MAML++'s derivative-order annealing)")
    g.add_argument("--adapt-only", choices=ADAPT_ONLY, help="head: adapt only the output layer (ANIL)")
    g.add_argument("--outer-clip", type=float, help="clip the meta-gradient's global norm")
    g.add_argument("--outer-lr", type=float, help="outer Adam learning rate")


@_reports()
def cmd_horizon(args: argparse.Namespace) -> int:
    import dataclasses

    from exolab import horizon, personalize

    if not args.horizons or min(args.horizons) <= 0:
        raise ValueError(f"--horizons must be positive milliseconds, got {args.horizons}")
    base = personalize.default_config()
    overrides = {k: v for k, v in (("epochs", args.epochs), ("eval_every", args.eval_every)) if v is not None}
    base = dataclasses.replace(base, small_data=args.small, seeds=args.seeds,
                               maml=dataclasses.replace(base.maml, **overrides))
    horizon.run(pathlib.Path(args.out), tuple(args.horizons), decoders=args.decoders, base=base,
                progress_factory=_Bar)
    return 0


def _csv(kind):
    def parse(text: str):
        try:
            return [kind(v) for v in text.split(",") if v]
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__}s, got {text!r}") from e

    return parse


@_reports()
def cmd_sweep(args: argparse.Namespace) -> int:
    import dataclasses

    from tqdm import tqdm

    from exolab import personalize, sweep
    from learners.maml import MAMLConfig
    from learners.networks.decoders import DECODERS
    from tasks.myo import SCENARIOS

    decoders = [personalize.DECODER_ALIASES.get(m, m) for m in args.models]
    bad = [m for m, d in zip(args.models, decoders, strict=True) if d not in DECODERS]
    if bad:
        raise ValueError(f"unknown model(s) {bad}; choose from attention, bilstm, cnn_bilstm, ibpa")
    if args.scenario not in SCENARIOS:
        raise ValueError(f"unknown --scenario {args.scenario!r}; choose from {', '.join(SCENARIOS)}")
    if args.seeds < 1 or min(args.ways + args.shots) < 1:
        raise ValueError("--seeds, --ways and --shots must be positive")
    mc = MAMLConfig(epochs=args.epochs, eval_every=args.eval_every or max(1, min(100, args.epochs // 4)),
                    windows_per_shot=args.windows)
    data_cfg = dataclasses.replace(personalize.default_config(), small_data=args.small)
    sweep.sweep(pathlib.Path(args.out), decoders, args.ways, args.shots, args.seeds, mc, data_cfg,
                scenario=args.scenario, devices=args.devices, group=args.group, decimate=args.decimate,
                bar_factory=lambda n: tqdm(total=n, desc="sweep", unit="config", file=sys.stderr))
    print((pathlib.Path(args.out) / "table.md").read_text())
    return 0


@_reports()
def cmd_scenarios(args: argparse.Namespace) -> int:
    from exolab import personalize, scenarios
    from learners.maml import MAMLConfig
    from learners.networks.decoders import DECODERS
    from tasks.myo import SCENARIOS

    decoder = personalize.DECODER_ALIASES.get(args.decoder, args.decoder)
    chosen = args.scenarios or list(SCENARIOS)
    bad = [s for s in chosen if s not in SCENARIOS]
    if decoder not in DECODERS or bad or args.seeds < 1:
        raise ValueError(f"need a decoder of {', '.join(DECODERS)}, scenarios of {', '.join(SCENARIOS)} and "
                         f"--seeds >= 1 (got {args.decoder!r}, {bad or chosen}, {args.seeds})")
    mc = MAMLConfig(epochs=args.epochs, eval_every=args.eval_every or max(1, args.epochs // 10),
                    windows_per_shot=args.windows)
    scenarios.run(pathlib.Path(args.out), decoder, mc, args.seeds, args.small, chosen, bar_factory=_Bar,
                  outer_decay=args.outer_decay, movement_split=args.movement_split)
    return 0


class _StepBar:
    """tqdm bar over environment steps showing the latest training episode return."""

    def __init__(self, total: int, desc: str = "ppo"):
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=desc, unit="step", unit_scale=True, file=sys.stderr, dynamic_ncols=True)

    def update(self, steps: int, record) -> None:
        self._bar.update(steps - self._bar.n)
        self._bar.set_postfix_str(f"return {record['episode_return']:.2f}")

    def close(self) -> None:
        self._bar.close()


class _TuneBar:
    """tqdm bar over optimiser steps showing the current loss."""

    def __init__(self, name: str, total: int):
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=f"tune {name}", unit="step", file=sys.stderr, dynamic_ncols=True)

    def update(self, steps: int, loss: float) -> None:
        self._bar.update(steps - self._bar.n)
        self._bar.set_postfix_str(f"loss {loss:.4f}")

    def close(self) -> None:
        self._bar.close()


@_reports()
def cmd_tune(args: argparse.Namespace) -> int:
    from exolab import tune

    kw = {k: v for k, v in (("steps", args.steps), ("lr", args.lr), ("tune_cycles", args.tune_cycles))
          if v is not None}
    job = tune.TuneJob(robot=args.robot, **kw)
    tune.run(job, _out_folder(args.out or f"runs/tune_{args.robot}"), progress_factory=_TuneBar)
    return 0


@_reports()
def cmd_bci(args: argparse.Namespace) -> int:
    from exolab import bci

    job = bci.BCIJob(
        data=args.data, subjects=args.subjects, channels=args.channels, fs=args.fs, baselines=not args.no_baselines,
        n_perm=args.permutations, window=args.window, decoders=tuple(d for d in args.decoders if d != "none"),
        protocols=tuple(args.protocols), optimizers=tuple(args.optimizers), lrs=tuple(args.lrs),
        epochs=args.epochs, batch=args.batch, exclude_rejected=not args.keep_rejected, seed=args.seed,
        demo=not args.no_demo, fold_mode=args.fold_mode, epoch_mode=args.epoch_mode)
    bci.run(job, pathlib.Path(args.out))
    return 0


@_reports()
def cmd_gait(args: argparse.Namespace) -> int:
    from exolab import gait

    job = gait.GaitJob(
        data=args.data, fs=args.fs, train_walks=args.train_walks, test_walks=args.test_walks,
        walk_s=args.walk_s, severity=args.severity, epochs=args.epochs, units=args.units,
        sweep_units=tuple(args.sweep_units), min_hold=args.min_hold, stim_demo=not args.no_stim,
        seed=args.seed, out=args.out)
    summary = gait.run(job)
    print((pathlib.Path(args.out) / "results.md").read_text())
    if "stim_demo" in summary:
        d = summary["stim_demo"]
        print(f"stimulation demo on {d['recording']}: {d['commands']} commands to nodes 1/2 over TCP, "
              f"{d['pulses']} pulses at 50 Hz, matches the schedule: {d['matches_schedule']}")
    print(f"wrote {args.out} in {summary['wall_s']:.0f} s")
    return 0


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"{text!r} is not HOST:PORT (e.g. 192.168.1.10:50043)")
    return host, int(port)


@_reports(*USER_ERRORS, TimeoutError, ConnectionError)
def cmd_bridge(args: argparse.Namespace) -> int:
    real = [f for f in ("port", "encoders", "emg") if getattr(args, f)]
    if real and args.sim:
        raise ValueError("--sim runs simulated devices; leave out --port/--encoders/--emg, or drop --sim")
    if real and len(real) < 3:
        missing = sorted({"port", "encoders", "emg"} - set(real))
        raise ValueError(f"the real rig needs --port, --encoders and --emg; missing: --{', --'.join(missing)}")
    if not real and not args.sim:
        raise ValueError("say where the devices are: --sim (simulated rig), or --port/--encoders/--emg")
    if args.experiment == "tracking":
        if real:
            raise ValueError("--experiment tracking compares the bridge with pure simulation: --sim only")
        return _bridge_tracking(args)
    from bridge import trigno
    from exolab import bridge_personalize as BP

    ports = None
    if real:
        emg = _host_port(args.emg)
        aux = _host_port(args.aux) if args.aux else (emg[0], 50044)
        try:
            gyro = [int(c) for c in args.aux_gyro.split(",") if c.strip()]
        except ValueError:
            raise ValueError(f"--aux-gyro {args.aux_gyro!r}: give 9 comma-separated channel numbers") from None
        ports = {"actuator": args.port, "encoders": args.encoders, "emg": emg, "aux": aux,
                 "aux_width": trigno.AUX_CHANNELS, "aux_gyro": tuple(gyro)}
    job = BP.OnlineJob(small_data=args.small_data, meta_epochs=args.meta_epochs, reps_task1=args.reps_task1,
                       reps_task2=args.reps_task2, rate_hz=args.rate or 100.0,
                       load_kg=2.0 if args.load_kg is None else args.load_kg, oracle=args.oracle,
                       adapt_rest_s=args.adapt_rest_s, adapt_steps=args.adapt_steps,
                       adapt_optimizer=args.adapt_optimizer, adapt_lr=args.adapt_lr,
                       seed=args.seed, out=str(_out_folder(args.out or "runs/bridge_personalize")))
    bar = _Bar("meta-training", job.meta_epochs)
    s = BP.run(job, progress=lambda e, n, r: bar.update(e, r), ports=ports)
    bar.close()
    print(BP.format_table(s))
    print(f"wrote {job.out}: summary.md, summary.json, repetitions.csv, loop.jsonl, session.png, figure6.png"
          + ("" if s["stopped"] == "done" else f"\nthe loop {s['stopped']}"))
    return 0 if s["stopped"] == "done" else 1


def _bridge_tracking(args: argparse.Namespace) -> int:
    from exolab import bridge_sim

    out = str(_out_folder(args.out or "runs/bridge_sim"))
    rate = args.rate or 250.0
    s = bridge_sim.run(bridge_sim.SimRig(seconds=args.seconds, rate_hz=rate, load_kg=args.load_kg or 0.0,
                                         delay_margin_ms=tuple(args.delay_margin_ms), out=out))
    fmt = lambda v: " / ".join(f"{x:.1f}" for x in v)  # noqa: E731
    print(f"exo3 through the bridge ({rate:g} Hz loop, pty links, {s['ticks']} ticks, tick period "
          f"{s['tick_period_ms']['mean']:.2f} ± {s['tick_period_ms']['sd']:.2f} ms)")
    print(f"tracking RMSE (deg, shoulder flexion / abduction / elbow): bridge {fmt(s['hil_rmse_deg'])}; "
          f"pure simulation {fmt(s['sim_rmse_deg'])}")
    for d, v in s["sim_rmse_deg_with_extra_delay_ms"].items():
        print(f"  pure simulation with {d} ms more actuation delay: {fmt(v)}")
    print(f"encoder frames {s['encoder_frames']} (lost {s['encoder_frames_lost']}), acknowledgements {s['acks']}, "
          f"plant steps skipped {s['plant_steps_skipped']}; wrote {out}")
    return 0


@_reports()
def cmd_rl(args: argparse.Namespace) -> int:
    from exolab import rl

    overrides = {k: v for k, v in (("total_timesteps", args.steps), ("num_envs", args.envs),
                                   ("seed", args.seed), ("fes_arm", args.fes_arm), ("algo", args.algo),
                                   ("devices", args.devices))
                 if v is not None}
    cfg = rl.config_for(args.env, **overrides)
    cfg.ppo.validate()
    rl.run(cfg, _out_folder(args.out or f"runs/rl_{args.env}"), progress_factory=_StepBar)
    return 0


DATASET_CACHE_NOTE = ("The myoelectric dataset is simulated once, then loaded from $EXOLAB_CACHE_DIR (default "
                      "~/.cache/exolab; EXOLAB_CACHE_DIR=off simulates it every time).")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="exolab",
        description="exolab: differentiable simulation and meta-learning for personalised assistive robotics.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="<command>")
    pz = sub.add_parser(
        "personalize",
        help="the main job: meta-train a myoelectric decoder (MAML), personalise it to unseen users",
        description="Meta-train the attention CNN-LSTM by MAML on 6 simulated users, personalise it to the 2 "
        "unseen users' new (loaded) movements from one repetition with 2 gradient steps, and compare with a "
        "pooled standalone model, pooled+fine-tuned, and training from scratch. Writes results.json, "
        "summary.md, curves.png, prediction.png, orbax checkpoints (a rerun resumes) and an exported decoder "
        "to --out.",
        epilog=DATASET_CACHE_NOTE,
    )
    pz.add_argument("--out", default="runs/personalize", help="output folder (default: %(default)s)")
    pz.add_argument("--devices", type=int, default=1,
                    help="split the seeds over this many devices (default: 1); --seeds must be a multiple")
    pz.add_argument("--data", default="synthetic", choices=("synthetic", "ninapro"),
                    help="simulated exo3 users (default) or real NinaPro DB1 recordings (see --data-dir)")
    pz.add_argument("--data-dir", help="--data ninapro: a folder of NinaPro DB1 exercise-1 files S<n>_A1_E1.mat "
                    "(default: ../shared/data/ninapro_db1_e1)")
    pz.add_argument("--test-subjects", type=_csv(int), help="--data ninapro: comma-separated subject numbers to "
                    "personalise to, never meta-trained on (default: the highest-numbered third of the folder's)")
    pz.add_argument("--no-calibration", action="store_true", help="--data ninapro: raw glove targets (default: "
                    "relative to each subject's rest posture before the first movement, for every learner)")
    pz.add_argument("--full", action="store_true", help="the study's scale: 4000 epochs, 5 seeds, ≈21 s repetitions")
    pz.add_argument("--decoder", default="attention", help="attention (default), bilstm, cnn_bilstm or ibpa")
    pz.add_argument("--epochs", type=int, help="outer epochs (default 100; 4000 with --full)")
    pz.add_argument("--eval-every", type=int, help="epochs between test evaluations (default 25; 100 --full)")
    _maml_flags(pz)
    pz.add_argument("--seeds", type=int, help="random restarts run as one vmapped program (default 1; 5 --full)")
    pz.add_argument("--horizon-ms", type=float, help="time from the window's end to the last predicted sample "
                    "(default: the dataset's, see docs/s1_personalisation.md)")
    pz.add_argument("--prior", default="auto", choices=("auto", "none", "hold", "velocity", "acceleration"),
                    help="the decoders predict the correction to this extrapolation of the encoder channels (default: "
                    "auto, the better of velocity and acceleration on the training users; none: the angles "
                    "themselves, as the study's decoder does)")
    pz.set_defaults(fn=cmd_personalize)
    hz = sub.add_parser(
        "horizon",
        help="joint-angle error against prediction horizon for the baselines (and the decoders), unseen users",
        description="Score the encoder extrapolations (hold, constant velocity, constant acceleration) at each "
        "horizon on the unseen users of `exolab personalize`'s scenario, apply the default-horizon rule on the "
        "training users, and with --decoders run `exolab personalize` at every horizon (one folder each, a "
        "rerun resumes). Writes results.json, table.md and horizon.png to --out.",
        epilog=DATASET_CACHE_NOTE,
    )
    hz.add_argument("--horizons", type=_csv(float), default=[40, 52, 80, 120, 160, 200, 250, 300],
                    help="comma-separated horizons, ms (default: 40,52,80,120,160,200,250,300)")
    hz.add_argument("--decoders", action="store_true", help="also train and score the learners at every horizon")
    hz.add_argument("--epochs", type=int, help="learners' outer epochs (default: as exolab personalize)")
    hz.add_argument("--eval-every", type=int, help="epochs between test evaluations (default: as personalize)")
    hz.add_argument("--seeds", type=int, default=1, help="learners' seeds (default: 1)")
    hz.add_argument("--small", action="store_true", help="the quick simulated dataset")
    hz.add_argument("--out", default="runs/horizon", help="output folder (default: %(default)s)")
    hz.set_defaults(fn=cmd_horizon)
    sw = sub.add_parser(
        "sweep",
        help="the study's Table I grid: decoders × N-way × K-shot × seeds, resumable",
        description="Meta-train every (decoder, N-way, K-shot) configuration by MAML with --seeds random restarts "
        "(one vmapped program per configuration, or per group with --group) and write results.csv, table.md, "
        "heatmap.png and curves/*.png to --out. A rerun skips configurations already done; one that cannot run "
        "is N/A.",
        epilog=DATASET_CACHE_NOTE,
    )
    sw.add_argument("--models", type=_csv(str), default=["attention", "bilstm", "cnn_bilstm", "ibpa"],
                    help="comma-separated decoders (default: attention,bilstm,cnn_bilstm,ibpa)")
    sw.add_argument("--ways", type=_csv(int), default=[5, 8, 10], help="N-way values (default: 5,8,10)")
    sw.add_argument("--shots", type=_csv(int), default=[1, 2, 3, 4], help="K-shot values (default: 1,2,3,4)")
    sw.add_argument("--seeds", type=int, default=5, help="random restarts per configuration (default: 5)")
    sw.add_argument("--epochs", type=int, default=4000, help="outer epochs per configuration (default: 4000)")
    sw.add_argument("--eval-every", type=int, help="epochs between evaluations (default: epochs/4, at most 100)")
    sw.add_argument("--windows", type=int, default=16, help="windows drawn per repetition (default: 16)")
    sw.add_argument("--scenario", default="new_users", help="adaptation scenario (default: new_users)")
    sw.add_argument("--small", action="store_true", help="the quick simulated dataset (tests, smoke runs)")
    sw.add_argument("--out", default="runs/sweep", help="output folder (default: %(default)s)")
    sw.add_argument("--devices", type=int, default=1,
                    help="split each configuration's seeds over this many devices (default: 1)")
    sw.add_argument("--group", choices=("none", "ways", "all"), default="none",
                    help="train configurations together as one padded program (same episodes and losses): "
                    "ways = the N values of each decoder and K, all = every configuration of a decoder "
                    "(default: none, one program each)")
    sw.add_argument("--decimate", type=int, help="the recurrent decoders read the window as means of blocks of "
                    "this many samples (their LSTMs scan W/decimate steps; default: make_decoder's, "
                    "learners.networks.decoders.DEFAULT_DECIMATE)")
    sw.set_defaults(fn=cmd_sweep)
    sc = sub.add_parser(
        "scenarios",
        help="the four adaptation scenarios: MAML vs the standalone model over seeds (the study's Fig. 5)",
        description="For each adaptation scenario, meta-train by MAML and train the standalone model with --seeds "
        "seeds (each its own split and initialisation, one vmapped program) and write fig5.png, table.md (final "
        "loss mean ± SD, paired t-test, failures above loss 2) and results.json to --out. Each learner checkpoints "
        "at every evaluation and each finished scenario is kept, so a stopped run rerun with the same settings "
        "resumes where it stopped.",
        epilog=DATASET_CACHE_NOTE,
    )
    sc.add_argument("--scenarios", type=_csv(str), help="comma-separated subset (default: all four)")
    sc.add_argument("--decoder", default="attention", help="attention (default), bilstm, cnn_bilstm or ibpa")
    sc.add_argument("--seeds", type=int, default=5, help="seeds, each with its own split (default: 5)")
    sc.add_argument("--epochs", type=int, default=4000, help="outer epochs (default: 4000)")
    sc.add_argument("--eval-every", type=int, help="epochs between evaluations (default: epochs/10)")
    sc.add_argument("--windows", type=int, default=16, help="windows drawn per repetition (default: 16)")
    sc.add_argument("--outer-decay", choices=("constant", "cosine"), default="constant",
                    help="MAML's outer learning rate over the epochs: constant (the study's; default) or cosine "
                    "decay to a tenth")
    sc.add_argument("--movement-split", choices=("load", "random"), default="load",
                    help="new_movements: train on the unloaded and test on the loaded movements (load; default) "
                    "or a random 11:3 split of the 14 movements per seed (random)")
    sc.add_argument("--small", action="store_true", help="the quick simulated dataset")
    sc.add_argument("--out", default="runs/scenarios", help="output folder (default: %(default)s)")
    sc.set_defaults(fn=cmd_scenarios)
    r = sub.add_parser(
        "rl",
        help="train PPO or Q-PPO on an environment and evaluate it the way its study did",
        description="Train PPO or Q-PPO (one jitted program per chunk of iterations, a progress bar over environment "
        "steps, orbax checkpoints: a rerun resumes) on --env and evaluate: greedy return (cartpole, mountaincar), "
        "the FES study's Table 1 and spasm test on the MJX arm (fes), success rate per target region "
        "(lap_reach), success and collisions (car_nav). Writes results.json, summary.md, plots and the exported "
        "policy to --out.",
    )
    r.add_argument("--env", default="cartpole", choices=("cartpole", "mountaincar", "fes", "lap_reach", "car_nav"),
                   help="environment (default: %(default)s)")
    r.add_argument("--algo", default="ppo", choices=("ppo", "qppo"), help="PPO (default) or the thesis's Q-PPO")
    r.add_argument("--steps", type=int, help="total environment steps (default: per environment, see exolab.rl)")
    r.add_argument("--envs", type=int, help="parallel environments (default: per environment)")
    r.add_argument("--fes-arm", choices=("model", "mjx"),
                   help="fes: train on the study's learned arm model (default) or on the MJX arm itself")
    r.add_argument("--seed", type=int, help="PRNG seed (default: 0)")
    r.add_argument("--devices", type=int,
                   help="PPO: split the environments over this many devices (default: 1); --envs must divide")
    r.add_argument("--out", help="output folder (default: runs/rl_<env>)")
    r.set_defaults(fn=cmd_rl)
    t = sub.add_parser(
        "tune",
        help="tune controller parameters by gradient descent through the MJX simulator",
        description="Gradient-based controller tuning through the simulator (forward-mode gradients of whole "
        "rollouts, vmapped over conditions, a stability guard that rejects diverging steps). elbow1: admittance "
        "M, D and the inverse-dynamics feed-forward gain for transparency, per payload and as functions of the "
        "payload mass, then the document's test (control off / hand-tuned / tuned × 0 / 1.1 kg, 10 "
        "flexion-extensions). exo3: PD gains per joint across simulated users for the study's step-response "
        "criteria (≤ 5 %% overshoot, ≤ 300 ms settling) against Kp = 32, Kd = 4.5. Writes results.json, "
        "summary.md, loss_history.png and a before/after plot to --out.",
    )
    t.add_argument("--robot", default="elbow1", choices=("elbow1", "exo3"), help="robot (default: %(default)s)")
    t.add_argument("--steps", type=int, help="optimiser steps per tuning (default: 60)")
    t.add_argument("--lr", type=float, help="Adam learning rate (default: 0.1)")
    t.add_argument("--tune-cycles", type=int, help="elbow1: flexion-extensions per tuning rollout (default: 2)")
    t.add_argument("--out", help="output folder (default: runs/tune_<robot>)")
    t.set_defaults(fn=cmd_tune)
    b = sub.add_parser(
        "bci",
        help="EEG motor imagery: three decoders within- and cross-subject, then the EEG-driven robot demo",
        description="Motor-imagery decoding on BCI Competition IV 2a or PhysioNet EEGMMIDB (--data) or the embedded "
        "synthetic generator: the field's baselines (CSP + LDA, tangent space + logistic regression, permutation "
        "chance), then EEGNetv4, ASTGCN and the study's CNN-LSTM, trained with Adam/RAdam under cosine annealing "
        "with best-on-validation parameters, evaluated within-subject (train T, test E) and leave-one-subject-out; "
        "accuracy, macro F1, Cohen's kappa, confusion matrices, McNemar's test between decoders and between "
        "optimiser/lr settings. Then the demo: decoded windows become commands (left hand: turn left, right "
        "hand: turn right, feet: forward 0.5 m, tongue: stop) sent as cmd_vel twists over loopback to the MJX "
        "diffdrive. Writes results.csv, results.md, mcnemar.md, summary.json and plots to --out; a rerun "
        "resumes from its checkpoints.",
    )
    b.add_argument("--data", help="folder with A01T.gdf … A09E.gdf (or the .npz port) and A0xE.mat labels, or "
                   "with EEGMMIDB's S###R##.edf (imagery runs 4, 6, 8, 10, 12, 14); default: the synthetic generator")
    b.add_argument("--subjects", type=int, help="the first N subjects (default: 9, or all in an EEGMMIDB folder)")
    b.add_argument("--channels", default="2a", choices=("2a", "all"),
                   help="EEGMMIDB: BCI IV 2a's 22 electrodes or all 64 (default: %(default)s)")
    b.add_argument("--fs", type=float, help="EEGMMIDB: resample to this rate, e.g. 250 (default: 160 Hz as recorded)")
    b.add_argument("--no-baselines", action="store_true", help="skip CSP + LDA, TS + LR and permutation chance")
    b.add_argument("--permutations", type=int, default=100,
                   help="label permutations for chance level (default: %(default)s; 0: none)")
    b.add_argument("--window", default="full", choices=("full", "mi"),
                   help="full = the study's 6 s from trial start, mi = 2–6 s (default: %(default)s)")
    b.add_argument("--decoders", type=_csv(str), default=["eegnet", "astgcn", "cnn_lstm"],
                   help="comma-separated (default: eegnet,astgcn,cnn_lstm; none: baselines only)")
    b.add_argument("--protocols", type=_csv(str), default=["within", "cross"],
                   help="comma-separated: within, cross, cv5 (MOABB's 5-fold), study_within, study_pooled "
                   "(the study's; default: within,cross)")
    b.add_argument("--optimizers", type=_csv(str), default=["adam"], help="adam, radam (default: adam)")
    b.add_argument("--lrs", type=_csv(float), default=[1e-3], help="learning rates (default: 1e-3)")
    b.add_argument("--epochs", type=int, default=300, help="epochs per training (default: %(default)s)")
    b.add_argument("--batch", type=int, default=64, help="minibatch size (default: %(default)s)")
    b.add_argument("--fold-mode", choices=("vmap", "loop"), help="train the folds as one vmapped program or one "
                   "after another (default: vmap on an accelerator, loop on CPU)")
    b.add_argument("--epoch-mode", choices=("scan", "host"), help="an epoch's minibatches as one jitted scan or one "
                   "call each (default: scan for cnn_lstm on an accelerator, else host; same result)")
    b.add_argument("--keep-rejected", action="store_true", help="keep the trials the experts marked as artefacts")
    b.add_argument("--no-demo", action="store_true", help="skip the EEG-driven robot demo")
    b.add_argument("--seed", type=int, default=0, help="PRNG seed and synthetic-data seed (default: %(default)s)")
    b.add_argument("--out", default="runs/bci", help="output folder (default: %(default)s)")
    b.set_defaults(fn=cmd_bci)
    g = sub.add_parser(
        "gait",
        help="gait-phase detection for the wearable stimulator: LSTM on synthetic and real walks, heel strikes",
        description="The thesis's gait-phase LSTM (54 units over a 40-sample window of 8 features: both legs' "
        "3-axis acceleration and magnitudes, rescaled to [-1, 1]; Adam 1e-3, batch 40, 80/20 split, learning "
        "rate divided by 5 on a validation plateau down to 1e-4). Trains on synthetic walks (with U-turns, "
        "irregular steps, shuffling and freezing) and, with --data, on gaitmap's two-foot walk and mobgap's "
        "lower-back recordings; tests across recordings and subjects; scores accuracy and heel-strike "
        "detection (precision/recall/F1 within ±50 ms, delays); streams the decisions to two simulated "
        "stimulator nodes over TCP. Writes results.csv, results.md, summary.json and plots to --out.",
    )
    g.add_argument("--data", help="folder holding gaitmap_feet/ and mobgap_lab/ (e.g. ../shared/data); "
                   "default: synthetic walks only")
    g.add_argument("--fs", type=float, default=100.0, help="sampling rate every recording is resampled to, Hz "
                   "(default: %(default)s)")
    g.add_argument("--train-walks", type=int, default=6, help="synthetic training walks, one subject each "
                   "(default: %(default)s)")
    g.add_argument("--test-walks", type=int, default=3, help="synthetic test walks of other subjects "
                   "(default: %(default)s)")
    g.add_argument("--walk-s", type=float, default=90.0, help="length of each synthetic walk, s "
                   "(default: %(default)s)")
    g.add_argument("--severity", type=float, default=0.5, help="Parkinsonian gait severity of the synthetic "
                   "walks, 0 = healthy … 1 (default: %(default)s)")
    g.add_argument("--epochs", type=int, default=15, help="training epochs (default: %(default)s)")
    g.add_argument("--units", type=int, default=54, help="LSTM units (default: %(default)s, the thesis's)")
    g.add_argument("--sweep-units", type=_csv(int), default=[], help="also train these unit counts on "
                   "synthetic → synthetic, e.g. 8,16,32,54,96 (the thesis's Figure 9)")
    g.add_argument("--min-hold", type=int, default=2, help="samples a new class must hold before a switch "
                   "counts as a heel strike (default: %(default)s)")
    g.add_argument("--no-stim", action="store_true", help="skip the stimulation demo")
    g.add_argument("--seed", type=int, default=0, help="PRNG and synthetic-data seed (default: %(default)s)")
    g.add_argument("--out", default="runs/gait", help="output folder (default: %(default)s)")
    g.set_defaults(fn=cmd_gait)
    br = sub.add_parser(
        "bridge",
        help="the hardware bridge: the study's online personalisation on a simulated rig (--sim) or a real one",
        description="Runs bridge.loop.ControlLoop (framed serial links to the actuator and encoder boards, the "
        "Trigno EMG/IMU stream, safety layer, watchdog, fsync'ed log) with the myoelectric decoder in the loop. "
        "--experiment personalize (default): meta-train the decoder on 6 simulated users (checkpoints in --out "
        "are reused), then a new user does task 1 (follow a displayed reach, hand within a 2 cm band) and task 2 "
        "(lift 2 kg onto a shoulder-level surface); the first repetition is the support set, 2 gradient steps "
        "run beside the loop and the new parameters are swapped in without stopping it; both tasks again. "
        "Reports the study's Figure 6: RMS EMG, RMS torque, trajectory MSE and failures, before vs after. With "
        "--sim the user is simulated (MJX exo3 + the dataset's EMG model) in a device process behind ptys and "
        "TCP; with --port/--encoders/--emg the same host side talks to the real rig and prints the task cues. "
        "--experiment tracking: the PD + gravity law alone through the bridge vs pure simulation (--sim).",
    )
    br.add_argument("--sim", action="store_true", help="simulated devices (boards on ptys, Trigno on TCP)")
    br.add_argument("--port", help="real rig: the actuator board's serial port, e.g. /dev/ttyACM0")
    br.add_argument("--encoders", help="real rig: the encoder board's serial port, e.g. /dev/ttyACM1")
    br.add_argument("--emg", help="real rig: the Trigno EMG stream as HOST:PORT (its SDK's 50043)")
    br.add_argument("--aux", help="real rig: the Trigno AUX (IMU) stream as HOST:PORT, 144 channels per frame "
                    "(default: the EMG host, port 50044)")
    br.add_argument("--aux-gyro", default="3,4,5,12,13,14,21,22,23", help="real rig: the 9 gyroscope channels "
                    "among the AUX port's 144 (default: sensors 1–3 with the per-sensor order acc, gyro, mag xyz; "
                    "check your SDK's layout)")
    br.add_argument("--experiment", default="personalize", choices=("personalize", "tracking"),
                    help="(default: %(default)s)")
    br.add_argument("--meta-epochs", type=int, default=100, help="personalize: meta-training epochs "
                    "(default: %(default)s, as `exolab personalize`)")
    br.add_argument("--reps-task1", type=int, default=3, help="personalize: task-1 repetitions per phase, the "
                    "first of them the support set (default: %(default)s)")
    br.add_argument("--reps-task2", type=int, default=5, help="personalize: task-2 repetitions per phase "
                    "(default: %(default)s, the study's)")
    br.add_argument("--adapt-steps", type=int, default=2, help="personalize: gradient steps of the adaptation "
                    "beside the loop (default: %(default)s, the study's inner loop)")
    br.add_argument("--adapt-rest-s", type=float, default=3.0, help="personalize: the rest between the phases, "
                    "while the adaptation runs (default: %(default)s)")
    br.add_argument("--adapt-optimizer", default="sgd", choices=("sgd", "adam"), help="(default: %(default)s)")
    br.add_argument("--adapt-lr", type=float, default=3e-4, help="(default: %(default)s)")
    br.add_argument("--oracle", action="store_true", help="personalize: the displayed movement itself as the "
                    "reference instead of the decoder (the upper bound)")
    br.add_argument("--small-data", action="store_true", help="personalize: meta-train on the quick simulated "
                    "dataset")
    br.add_argument("--seed", type=int, default=0, help="(default: %(default)s)")
    br.add_argument("--seconds", type=float, default=4.0, help="tracking: length of the reach and return "
                    "(default: %(default)s)")
    br.add_argument("--rate", type=float, help="control-loop rate, Hz (default: 100 personalize, 250 tracking)")
    br.add_argument("--load-kg", type=float, help="load in the hand (default: 2 in task 2, 0 for tracking)")
    br.add_argument("--delay-margin-ms", type=_csv(float), default=[5.0, 10.0, 20.0],
                    help="tracking: extra actuation delays to try in pure simulation (default: 5,10,20)")
    br.add_argument("--out", help="output folder (default: runs/bridge_personalize or runs/bridge_sim)")
    br.set_defaults(fn=cmd_bridge)
    s = sub.add_parser(
        "simulate",
        help="simulate every robot with a scripted controller, print a summary table, write plots",
        description="Simulate every robot (batched over users/payloads/episodes, one jitted scan each), "
        "print a summary table and write one PNG of each rollout (plus a rendered frame where "
        "offscreen rendering works) to --out.",
    )
    s.add_argument("--out", default="runs/simulate", help="output folder (default: %(default)s)")
    s.add_argument("--models", default="", help=f"comma-separated subset of: {', '.join(ALL_MODELS)}")
    s.add_argument("--no-render", action="store_true", help="skip the offscreen rendered frames")
    s.set_defaults(fn=cmd_simulate)
    m = sub.add_parser(
        "models",
        help="list the robots with their sizes and sensors",
        description="List every robot of the registry: observation/action sizes, control period, sensors.",
    )
    m.add_argument("--config", action="store_true", help="also print each default config")
    m.set_defaults(fn=cmd_models)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    raise SystemExit(main())

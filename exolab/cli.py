"""The `exolab` command line: `exolab <subcommand> --help` describes each."""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile

from mjx_models import ALL_MODELS


def _atomic_write_text(path: pathlib.Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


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
        if record is not None:
            import numpy as np

            self._bar.set_postfix_str(f"test MSE before {np.mean(record['test/before']):.3f} "
                                      f"after {np.mean(record['test/after']):.3f}")

    def close(self) -> None:
        self._bar.close()


def cmd_personalize(args: argparse.Namespace) -> int:
    import dataclasses

    from exolab import personalize

    cfg = personalize.default_config(full=args.full, data=args.data)
    decoder = personalize.DECODER_ALIASES.get(args.decoder, args.decoder)
    from learners.networks.decoders import DECODERS

    if decoder not in DECODERS:
        print(f"error: unknown --decoder {args.decoder!r}; choose from {', '.join(DECODERS)} "
              f"(or the aliases {', '.join(personalize.DECODER_ALIASES)})", file=sys.stderr)
        return 2
    overrides = {k: v for k, v in (("epochs", args.epochs), ("eval_every", args.eval_every)) if v is not None}
    try:
        maml = dataclasses.replace(cfg.maml, **overrides)
        cfg = dataclasses.replace(cfg, decoder=decoder, maml=maml,
                                  seeds=args.seeds if args.seeds is not None else cfg.seeds)
        if cfg.seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {cfg.seeds}")
        personalize.run(cfg, pathlib.Path(args.out), progress_factory=_Bar)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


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
    )
    pz.add_argument("--out", default="runs/personalize", help="output folder (default: %(default)s)")
    pz.add_argument("--data", default="synthetic", choices=("synthetic", "ninapro"),
                    help="simulated exo3 users (default) or the real NinaPro DB1 files in ../shared/data")
    pz.add_argument("--full", action="store_true", help="the study's scale: 4000 epochs, 5 seeds")
    pz.add_argument("--decoder", default="attention", help="attention (default), bilstm, cnn_bilstm or ibpa")
    pz.add_argument("--epochs", type=int, help="outer epochs (default 300; 4000 with --full)")
    pz.add_argument("--eval-every", type=int, help="epochs between test evaluations (default 50; 100 --full)")
    pz.add_argument("--seeds", type=int, help="random restarts run as one vmapped program (default 1; 5 --full)")
    pz.set_defaults(fn=cmd_personalize)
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

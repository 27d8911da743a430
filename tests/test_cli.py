"""The `exolab` CLI: --help everywhere, `models`, and `simulate` on a small subset."""

import dataclasses
import json
import re
import subprocess
import sys

import matplotlib.pyplot as plt
import pytest

from exolab.cli import COMMANDS, main
from mjx_models import ALL_MODELS


@pytest.mark.parametrize("argv", [["--help"], ["simulate", "--help"], ["models", "--help"]])
def test_help_on_every_subcommand(argv, capsys):
    assert main(argv) == 0
    assert "usage: exolab" in capsys.readouterr().out


def _help(command: str, capsys, *extra: str) -> str:
    """`exolab <command> --help` as one line of words (tyro's boxes and line breaks removed)."""
    assert main([command, *extra, "--help"]) == 0
    return " ".join(re.sub("[│╭╮╰╯─]", " ", capsys.readouterr().out).split())


def test_every_subcommand_has_help_text():
    for name, command in COMMANDS.items():
        assert command.summary and command.description, name


@pytest.mark.parametrize("command", ["personalize", "sweep", "scenarios"])
def test_jobs_on_the_simulated_dataset_say_where_it_is_cached(command, capsys):
    assert "EXOLAB_CACHE_DIR=off" in _help(command, capsys)


def _shown(value) -> str:
    if isinstance(value, tuple):
        return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) or "''"
    return str(value)


def _fields(config):
    """(field, default) of a config and of the configs nested in it, as the CLI flattens them."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield from _fields(value)
        else:
            yield f, value


# one field's help text per job: the comment (or docstring) beside the field in its config class
DOCS = {
    "personalize": ("--seeds", "random restarts run as one vmapped program"),
    "horizon": ("--horizons", "prediction horizons to score, ms"),
    "sweep": ("--windows", "windows drawn per repetition"),
    "scenarios": ("--outer-decay", "constant (the study's) or cosine decay to a tenth"),
    "rl": ("--fes-arm", "fes: train on the study's learned arm model or the MJX arm itself"),
    "tune": ("--tune-cycles", "elbow1: flexion-extensions per tuning rollout"),
    "bci": ("--permutations", "label permutations for the chance level"),
    "gait": ("--walk-s", "length of each synthetic walk, s"),
    "bridge": ("--adapt-lr", "the adaptation's learning rate"),
    "simulate": ("--no-render", "also an offscreen rendered frame of each robot"),
}


@pytest.mark.parametrize("command", sorted(DOCS))
def test_help_shows_each_fields_doc_and_the_dataclass_default(command, capsys):
    text = _help(command, capsys)
    flag, doc = DOCS[command]
    assert re.search(rf"{re.escape(flag)}\b[^│]*?{re.escape(doc)}", text), (flag, doc)
    cls = COMMANDS[command].config
    cls = cls if isinstance(cls, type) else cls([])
    checked = 0
    text = text[text.index("show this help message and exit"):]  # the options, after the description
    for f, value in _fields(cls()):
        nested = isinstance(value, tuple) and any(isinstance(v, tuple) for v in value)
        if nested or not isinstance(value, bool | int | float | str | tuple):
            continue
        at = re.search(rf" --{f.name.replace('_', '-')}[ ,]", text)
        assert at, f.name
        # the first default printed after the flag is its own: the dataclass's (a change to either shows here)
        after = text[at.start():]
        printed = after[after.index("(default: "):].replace(" ", "")  # a long default may be wrapped
        assert printed.startswith(f"(default:{_shown(value)})".replace(" ", "")), f.name
        checked += 1
    assert checked >= 2


def test_help_defaults_follow_a_preset_and_the_chosen_experiment(capsys):
    from exolab import bridge_sim, personalize

    full = personalize.default_config(full=True)
    assert f"outer epochs (default: {full.maml.epochs})" in _help("personalize", capsys, "--full")
    assert f"control-loop rate, Hz (default: {bridge_sim.SimRig().rate_hz})" in _help(
        "bridge", capsys, "--experiment", "tracking")


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_a_batch_job_takes_a_config_file_and_flags_override_it(suffix, tmp_path, monkeypatch):
    from exolab import sweep

    seen = []

    def run(cfg, out, progress=None):  # the job itself is tests/test_sweep.py's
        seen.append((cfg, out))
        out.mkdir(parents=True)
        (out / "table.md").write_text("the table")
        return []

    monkeypatch.setattr(sweep, "run", run)
    path = tmp_path / f"grid{suffix}"
    values = {"models": ["bilstm"], "ways": [2, 3], "seeds": 3, "small": True, "group": "ways"}
    path.write_text(json.dumps(values) if suffix == ".json" else
                    'models = ["bilstm"]\nways = [2, 3]\nseeds = 3\nsmall = true\ngroup = "ways"\n')
    assert main(["sweep", "--config", str(path), "--seeds", "2", "--out", str(tmp_path / "o")]) == 0
    cfg, out = seen[0]
    assert (cfg.models, cfg.ways, cfg.seeds, cfg.small, cfg.group) == (("bilstm",), (2, 3), 2, True, "ways")
    assert cfg.shots == sweep.SweepJob().shots and out == tmp_path / "o"


@pytest.mark.parametrize("command", ["scenarios", "horizon", "bci", "rl"])
def test_every_batch_job_reads_a_config_file(command, tmp_path, monkeypatch):
    import importlib

    module = importlib.import_module(f"exolab.{command}")
    seen = []
    monkeypatch.setattr(module, "run", lambda cfg, out, progress=None: seen.append(cfg) or {})
    field = {"scenarios": ("seeds", 2), "horizon": ("seeds", 2), "bci": ("epochs", 7), "rl": ("seed", 4)}[command]
    path = tmp_path / "job.toml"
    path.write_text(f"{field[0]} = {field[1]}\n")
    assert main([command, "--config", str(path), "--out", str(tmp_path / "o")]) == 0
    assert getattr(seen[0], field[0]) == field[1]


@pytest.mark.parametrize("argv, says", [
    (["sweep", "--seeds", "many"], "--seeds"),
    (["sweep", "--ways", "5,x"], "--ways"),
    (["scenarios", "--outer-decay", "step"], "--outer-decay"),
    (["sweep", "--no-such-flag", "1"], "--no-such-flag"),
])
def test_a_bad_value_is_refused_naming_the_flag(argv, says, capsys):
    assert main(argv) == 2
    assert says in capsys.readouterr().err


def test_a_bad_config_file_is_refused_clearly(tmp_path, capsys):
    assert main(["sweep", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "error: --config" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("seeds = [\n")
    assert main(["sweep", "--config", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("sedes = 3\n")
    assert main(["sweep", "--config", str(unknown)]) == 2
    assert "--sedes" in capsys.readouterr().err


def test_an_unknown_command_is_refused(capsys):
    assert main(["train"]) == 2
    assert "unknown command 'train'" in capsys.readouterr().err


def test_module_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "exolab.cli", "--help"], capture_output=True, text=True, check=True)
    assert "simulate" in out.stdout and "models" in out.stdout


def test_models_lists_every_robot(capsys):
    assert main(["models"]) == 0
    out = capsys.readouterr().out
    for name in ALL_MODELS:
        assert f"{name}: obs" in out


def test_simulate_writes_table_plot_and_json(tmp_path, capsys):
    assert main(["simulate", "--models", "fes_elbow", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "fes_elbow" in out and "env-steps/s" in out
    img = plt.imread(tmp_path / "fes_elbow.png")
    assert img.shape[0] > 400 and img.shape[1] > 600
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary[0]["model"] == "fes_elbow" and summary[0]["finite"]
    render = summary[0]["render"]
    if render.endswith(".png"):  # offscreen rendering worked: it must be a real frame
        frame = plt.imread(render)
        assert frame.shape[:2] == (360, 480) and frame[..., :3].std() > 0.01
    else:
        assert render.startswith("offscreen rendering"), render


def test_simulate_rejects_unknown_model(capsys):
    assert main(["simulate", "--models", "exo4", "--no-render"]) == 2
    assert "choose from" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["personalize", "--seeds", "3", "--devices", "2"],
                                  ["sweep", "--seeds", "3", "--devices", "2", "--small"]])
def test_seeds_that_do_not_divide_over_devices_are_refused(argv, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert "must be a positive multiple of --devices" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["bci", "--decoders", "eegnet,shallow"], "unknown decoder"),
    (["bci", "--protocols", "within,session"], "unknown protocol"),
    (["bci", "--subjects", "2"], "needs ≥ 3 subjects"),
    (["bci", "--subjects", "12"], "1..9"),
    (["bci", "--optimizers", "sgd"], "adam"),
    (["bci", "--data", "/nonexistent/bciiv2a", "--subjects", "3"], "--data DIR"),
])
def test_bci_bad_input_is_refused_clearly(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "bci")]) == 2
    assert message in capsys.readouterr().err


def test_a_commands_user_errors_exit_2_with_the_message_and_bugs_still_raise(capsys):
    from exolab.cli import _reports

    def command(error):
        @_reports(ValueError, TimeoutError)
        def cmd(args):
            raise error
        return cmd

    assert command(TimeoutError("no frames from the encoders for 0.5 s"))(None) == 2
    assert capsys.readouterr().err == "error: no frames from the encoders for 0.5 s\n"
    with pytest.raises(KeyError):  # not a user error: the traceback is kept
        command(KeyError("q"))(None)

    @_reports()  # the default: ValueError and FileNotFoundError
    def missing(args):
        raise FileNotFoundError("no data in /x")

    assert missing(None) == 2 and "no data in /x" in capsys.readouterr().err
    assert _reports()(lambda args: 0)(None) == 0

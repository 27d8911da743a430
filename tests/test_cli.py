"""The `exolab` CLI: --help everywhere, `models`, and `simulate` on a small subset."""

import json
import subprocess
import sys

import matplotlib.pyplot as plt
import pytest

from exolab.cli import build_parser, main
from mjx_models import ALL_MODELS


@pytest.mark.parametrize("argv", [["--help"], ["simulate", "--help"], ["models", "--help"]])
def test_help_on_every_subcommand(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 0
    assert "usage: exolab" in capsys.readouterr().out


def test_every_subcommand_has_help_text():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, parser in sub.choices.items():
        assert parser.description, name


@pytest.mark.parametrize("command", ["personalize", "sweep", "scenarios"])
def test_jobs_on_the_simulated_dataset_say_where_it_is_cached(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert "EXOLAB_CACHE_DIR=off" in " ".join(capsys.readouterr().out.split())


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

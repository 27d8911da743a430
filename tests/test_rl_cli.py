"""`exolab rl`: a tiny CartPole run writes results, plots and a loadable policy; bad options fail clearly."""

import json

import numpy as np
import pytest

from exolab.cli import main
from learners import export


def test_rl_cartpole_end_to_end(tmp_path, capsys):
    out = tmp_path / "cp"
    assert main(["rl", "--env", "cartpole", "--steps", "4096", "--out", str(out)]) == 0
    r = json.loads((out / "results.json").read_text())
    assert r["env_steps"] == 4096 and len(r["evaluation"]["returns"]) == 10
    for f in ("summary.md", "learning_curve.png"):
        assert (out / f).stat().st_size > 0
    pol = export.load(out / "policy")
    a = pol(np.zeros((3, 4), np.float32))
    assert a.shape == (3,) and set(np.unique(a)) <= {0, 1}
    assert "greedy return over 10 episodes" in capsys.readouterr().out
    # a rerun finds the finished checkpoint and does not train again
    assert main(["rl", "--env", "cartpole", "--steps", "4096", "--out", str(out)]) == 0
    # ... but one with other settings refuses the folder
    assert main(["rl", "--env", "cartpole", "--steps", "8192", "--out", str(out)]) == 2
    assert "was made by" in capsys.readouterr().err


@pytest.mark.parametrize("argv, msg", [(["--steps", "0"], "total_timesteps must be >= 1"),
                                       (["--envs", "0"], "num_envs must be >= 1"),
                                       (["--envs", "6", "--devices", "4"], "does not divide over 4 devices"),
                                       (["--algo", "qppo", "--devices", "2"], "Q-PPO runs on one device")])
def test_rl_bad_options(tmp_path, capsys, argv, msg):
    assert main(["rl", "--env", "cartpole", "--out", str(tmp_path), *argv]) == 2
    assert msg in capsys.readouterr().err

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


def test_rl_seeds_train_each_seed_and_summarise_them(tmp_path, capsys):
    out = tmp_path / "cp"
    assert main(["rl", "--env", "cartpole", "--steps", "4096", "--seeds", "2", "--seed", "3", "--out", str(out)]) == 0
    per = {s: json.loads((out / f"seed{s}" / "results.json").read_text()) for s in (3, 4)}
    assert [per[s]["description"]["seed"] for s in (3, 4)] == [3, 4]
    summary = json.loads((out / "seeds.json").read_text())
    assert summary["seeds"] == [3, 4]
    m = summary["metrics"]["greedy_return_mean"]
    want = [per[s]["evaluation"]["greedy_return_mean"] for s in (3, 4)]
    assert m["per_seed"] == pytest.approx(want) and m["mean"] == pytest.approx(np.mean(want))
    assert m["sd"] == pytest.approx(np.std(want, ddof=1))
    text = (out / "seeds.md").read_text()
    assert "2 seeds (3–4)" in text and "| greedy_return_mean |" in text
    assert "seed 3" in capsys.readouterr().out
    assert main(["rl", "--env", "cartpole", "--seeds", "0", "--out", str(tmp_path / "x")]) == 2
    assert "seeds must be >= 1" in capsys.readouterr().err


def test_rl_qppo_variant_reaches_the_trained_config(tmp_path, monkeypatch):
    from exolab import rl

    seen = []
    monkeypatch.setattr(rl, "run_config", lambda cfg, out, progress=None, log=print: seen.append(cfg) or {})
    for variant in ("thesis", "legacy"):
        assert main(["rl", "--env", "cartpole", "--algo", "qppo", "--qppo-variant", variant,
                     "--out", str(tmp_path / variant)]) == 0
    assert [c.qppo_variant for c in seen] == ["thesis", "legacy"]
    assert [rl.qppo_config(c).variant for c in seen] == ["thesis", "legacy"]
    # the legacy variant keeps the environment's PPO defaults, the thesis variant Table V's policy learning rate
    assert seen[1].ppo == rl.ppo_defaults("cartpole", "legacy") and seen[0].ppo.lr == 1e-3


def test_rl_ppo_variant_picks_the_algorithm_and_keeps_the_environments_settings(tmp_path, monkeypatch):
    from exolab import rl
    from learners.ppo import LEGACY, PPOConfig

    seen = []
    monkeypatch.setattr(rl, "run_config", lambda cfg, out, progress=None, log=print: seen.append(cfg) or {})
    for variant in ([], ["--ppo-variant", "current"], ["--ppo-variant", "legacy"]):
        assert main(["rl", "--env", "fes", *variant, "--out", str(tmp_path / "x")]) == 0
    default, current, legacy = seen
    assert default.ppo_variant == rl.DEFAULT_VARIANT["fes"] and default.ppo == rl.DEFAULTS["fes"]
    assert (current.ppo_variant, legacy.ppo_variant) == ("current", "legacy")
    for cfg in (current, legacy):  # the environment's hyper-parameters either way
        assert all(getattr(cfg.ppo, k) == v for k, v in rl.ENV_PPO["fes"].items())
    # the algorithm's own choices: PPOConfig()'s, or LEGACY's where the environment sets none
    free = set(LEGACY) - set(rl.ENV_PPO["fes"])
    assert all(getattr(current.ppo, k) == getattr(PPOConfig(), k) for k in free)
    assert all(getattr(legacy.ppo, k) == LEGACY[k] for k in free)
    assert current.ppo != legacy.ppo


def test_seed_summary_skips_missing_statistics():
    from exolab.rl import seed_summary

    runs = {0: {"evaluation": {"a": {"mean": 1.0, "sd": 0.1}, "b": {"mean": None}, "c": 2, "returns": [1, 2]},
                "train_wall_s": 5.0},
            1: {"evaluation": {"a": {"mean": 3.0, "sd": 0.1}, "b": {"mean": 4.0}, "c": 4, "returns": [1, 2]},
                "train_wall_s": 7.0}}
    m = seed_summary(runs)["metrics"]
    assert set(m) == {"a", "b", "c", "train_wall_s"}
    assert m["a"]["mean"] == 2.0 and m["b"]["n"] == 1 and m["b"]["sd"] is None and m["b"]["per_seed"] == [None, 4.0]

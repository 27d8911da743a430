"""`exolab horizon`: the default-horizon rule, and the kinematic sweep on the small simulated dataset."""

import dataclasses

import numpy as np
import pytest

from exolab import cli, horizon, personalize


def test_the_rule_picks_the_shortest_horizon_where_constant_velocity_leaves_the_encoder_noise():
    noise = horizon.encoder_noise_deg(4096)
    assert noise == pytest.approx(360 / 4096 / np.sqrt(12))
    v = horizon.BASELINES["velocity"]
    errs = {40: {v: 2 * noise}, 80: {v: 9 * noise}, 120: {v: 11 * noise}, 200: {v: 50 * noise}}
    assert horizon.default_horizon(errs, 4096) == 120
    assert horizon.default_horizon(errs, 4096, multiple=60) == 200  # none exceeds: the longest measured


def test_kinematic_sweep_writes_a_table_a_plot_and_errors_that_grow_with_horizon(tmp_path):
    base = dataclasses.replace(personalize.default_config(), small_data=True)
    r = horizon.run(horizon.HorizonJob(horizons=(40, 200)), tmp_path, base=base, log=lambda *a: None)
    cv = horizon.BASELINES["velocity"]
    hold = horizon.BASELINES["hold"]
    for errs in (r["train_users_rmse_deg"], r["test_users_rmse_deg"]):
        assert errs[200][cv] > errs[40][cv] and errs[200][hold] > errs[40][hold] > 0
    assert r["default_horizon_ms"] in (40, 200)
    assert (tmp_path / "horizon.png").stat().st_size > 10_000
    assert "Default horizon" in (tmp_path / "table.md").read_text()


def test_cli_refuses_nonpositive_horizons(capsys):
    assert cli.main(["horizon", "--horizons", "0,40", "--out", "/tmp/exolab-unused"]) == 2
    assert "--horizons" in capsys.readouterr().err
    assert cli.main(["personalize", "--horizon-ms", "-5", "--out", "/tmp/exolab-unused"]) == 2

import dataclasses

import pytest

from mjx_models import ALL_MODELS, get_default_config, load


def test_all_models_listed():
    assert set(ALL_MODELS) == {"exo3", "elbow1", "fes_elbow", "laparoscope", "diffdrive"}


def test_fresh_frozen_config_per_call():
    a, b = get_default_config("exo3"), get_default_config("exo3")
    assert a == b and a is not b
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.kp = 1.0


def test_overrides_do_not_mutate_callers_config():
    cfg = get_default_config("diffdrive")
    robot = load("diffdrive", config=cfg, config_overrides={"n_obstacles": 3})
    assert robot.config.n_obstacles == 3 and cfg.n_obstacles == 0
    assert robot.observation_size == 8 + 3 * 3


def test_unknown_model_and_field_errors_say_what_to_do():
    with pytest.raises(ValueError, match="choose one of"):
        load("exo4")
    with pytest.raises(ValueError, match="valid fields are"):
        load("exo3", config_overrides={"kpp": 3})


def test_bad_timestep_ratio_is_rejected():
    with pytest.raises(ValueError, match="integer multiple"):
        load("fes_elbow", config_overrides={"ctrl_dt": 0.0123})

"""Reinforcement-learning environments on the Brax `Env` interface (reset(key) → State, step(state, action) → State).

Every environment takes actions in [-1, 1] (continuous) or an integer index (discrete, `env.discrete`), ends
episodes itself (`state.done`), and marks time-limit endings in `state.info["truncation"]` so a learner can
bootstrap them. `make(name, **overrides)` builds one by name; `ENVS` lists the names. `lap_reach` and `car_nav`
are the thesis's environments as it defines them; `lap_reach_shaped` and `car_nav_shaped` the earlier shaped
variants (early termination on reaching, their own rewards), which the recorded S4 results used.
"""

from __future__ import annotations

from typing import Any

ENVS = ("cartpole", "mountaincar", "fes_reach", "fes_reach_model", "lap_reach", "lap_reach_shaped", "car_nav",
        "car_nav_shaped")


def make(name: str, **kwargs: Any):
    """The environment `name` (one of `ENVS`); keyword arguments go to its constructor."""
    if name in ("cartpole", "mountaincar"):
        from tasks.rl.classic import GymnaxEnv

        return GymnaxEnv({"cartpole": "CartPole-v1", "mountaincar": "MountainCar-v0"}[name], **kwargs)
    if name in ("fes_reach", "fes_reach_model"):
        from tasks.rl.fes_reach import FesReach

        if name == "fes_reach_model" and "arm_model" not in kwargs:
            raise ValueError("fes_reach_model needs arm_model=: fit one with tasks.rl.fes_arm_model.fit_arm_model")
        return FesReach(**kwargs)
    if name in ("lap_reach", "lap_reach_shaped"):
        from tasks.rl.lap_reach import LapReach

        return LapReach(variant="thesis" if name == "lap_reach" else "shaped", **kwargs)
    if name == "car_nav":
        from tasks.rl.car_nav import CarNavThesis

        return CarNavThesis(**kwargs)
    if name == "car_nav_shaped":
        from tasks.rl.car_nav import CarNav

        return CarNav(**kwargs)
    raise ValueError(f"unknown environment {name!r}; choose one of {', '.join(ENVS)}")

"""Registry of every robot: `ALL_MODELS`, `load(name, config=None, config_overrides=None)`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from mjx_models import diffdrive, elbow1, exo3, fes_elbow, laparoscope
from mjx_models.base import MjxRobot

_MODELS: dict[str, tuple[Callable[[], Any], type[MjxRobot]]] = {
    "exo3": (exo3.default_config, exo3.Exo3),
    "elbow1": (elbow1.default_config, elbow1.Elbow1),
    "fes_elbow": (fes_elbow.default_config, fes_elbow.FesElbow),
    "laparoscope": (laparoscope.default_config, laparoscope.Laparoscope),
    "diffdrive": (diffdrive.default_config, diffdrive.DiffDrive),
}
ALL_MODELS: tuple[str, ...] = tuple(_MODELS)


def get_default_config(name: str) -> Any:
    """A fresh default config (a frozen dataclass) for robot `name`."""
    return _MODELS[_check(name)][0]()


def load(name: str, config: Any = None, config_overrides: dict[str, Any] | None = None) -> MjxRobot:
    """Build robot `name` from `config` (default: a fresh default) with `config_overrides` applied.

    The caller's config is never mutated: overrides produce a new frozen config.
    """
    default_fn, cls = _MODELS[_check(name)]
    config = default_fn() if config is None else config
    if config_overrides:
        fields = {f.name for f in dataclasses.fields(config)}
        unknown = sorted(set(config_overrides) - fields)
        if unknown:
            raise ValueError(f"{name}: unknown config field(s) {unknown}; valid fields are {sorted(fields)}")
        config = dataclasses.replace(config, **config_overrides)
    return cls(config)


def _check(name: str) -> str:
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(ALL_MODELS)}")
    return name

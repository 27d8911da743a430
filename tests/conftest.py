"""Shared fixtures: one robot instance per model per test session, so jitted functions are reused."""

import os

import pytest

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

from mjx_models import ALL_MODELS, load  # noqa: E402

_ROBOTS = {}


def robot_for(name: str, **overrides):
    key = (name, tuple(sorted(overrides.items())))
    if key not in _ROBOTS:
        _ROBOTS[key] = load(name, config_overrides=overrides or None)
    return _ROBOTS[key]


@pytest.fixture(params=ALL_MODELS)
def any_robot(request):
    return robot_for(request.param)


def central_fd(f, x, eps):
    """Central finite-difference gradient of scalar f at a flat float array x."""
    import numpy as np

    x = np.asarray(x, np.float64)
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = eps[i] if np.ndim(eps) else eps
        g.flat[i] = (float(f(x + e)) - float(f(x - e))) / (2 * e.flat[i])
    return g

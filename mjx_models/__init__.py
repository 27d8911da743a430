"""MJX models of every exolab robot; `load(name)` builds one (see `registry`)."""

import contextlib
import io

# mujoco.mjx prints a notice when the optional warp backend is absent; keep output clean.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: F401

from mjx_models.base import MjxRobot, State  # noqa: E402
from mjx_models.registry import ALL_MODELS, get_default_config, load  # noqa: E402

__all__ = ["ALL_MODELS", "MjxRobot", "State", "get_default_config", "load"]

"""What every exolab robot shares: the `State` pytree, named sensors, the MJX base class.

A robot is a class in the mujoco_playground style: it loads its MJCF once, calls
`mjx.put_model` once, and exposes pure `reset(rng)` / `step(state, action)`.
Every robot also exposes `reset_with(model, rng)` / `step_with(model, state,
action)`, the same functions with the `mjx.Model` passed explicitly, so that a
batched model (one per simulated user) can be `vmap`ped with its `in_axes`.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx

ASSETS = pathlib.Path(__file__).parent / "assets"


@struct.dataclass
class State:
    """Environment state (Brax `envs/base.py` shape).

    data:    the MJX physics state.
    obs:     (observation_size,) float32.
    reward:  () float32.
    done:    () float32, 1.0 when the episode ended (e.g. a divergence).
    metrics: name -> () array; reward terms are logged as `reward/<term>`.
    info:    name -> array; controller/actuator internals carried between steps.
    """

    data: mjx.Data
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]


def batched_in_axes(model: mjx.Model, fields: dict[str, jax.Array]) -> tuple[mjx.Model, mjx.Model]:
    """Replace `fields` of `model` by batched arrays; return (batched_model, in_axes).

    in_axes has 0 at the replaced fields and None elsewhere, ready for
    `jax.vmap(fn, in_axes=(in_axes, ...))` (playground's `randomize.py` pattern).
    """
    in_axes = jax.tree.map(lambda _: None, model)
    in_axes = in_axes.tree_replace({k: 0 for k in fields})
    return model.tree_replace(fields), in_axes


class MjxRobot:
    """Base class: MJCF loading, substepping, named sensors, bookkeeping.

    Subclasses set `name`, implement `_build_xml(config) -> str`, `reset_with`
    and `step_with`. The config is a frozen dataclass with at least `ctrl_dt`,
    `sim_dt`, `solver_iterations` and `ls_iterations`.
    """

    name: str = ""

    def __init__(self, config: Any):
        if not dataclasses.is_dataclass(config):
            raise TypeError(f"{self.name}: config must be a dataclass, got {type(config).__name__}")
        n_sub = config.ctrl_dt / config.sim_dt
        if config.sim_dt <= 0 or abs(n_sub - round(n_sub)) > 1e-6 or round(n_sub) < 1:
            raise ValueError(
                f"{self.name}: ctrl_dt ({config.ctrl_dt}) must be a positive integer multiple of "
                f"sim_dt ({config.sim_dt})"
            )
        self._config = config
        self._n_substeps = int(round(n_sub))
        mj_model = mujoco.MjModel.from_xml_string(self._build_xml(config))
        mj_model.opt.timestep = config.sim_dt
        mj_model.opt.iterations = config.solver_iterations
        mj_model.opt.ls_iterations = config.ls_iterations
        self._mj_model = mj_model
        self._mjx_model = mjx.put_model(mj_model)
        self._sensors = {
            mj_model.sensor(i).name: (int(mj_model.sensor_adr[i]), int(mj_model.sensor_dim[i]))
            for i in range(mj_model.nsensor)
        }

    # -- subclass interface -------------------------------------------------
    def _build_xml(self, config: Any) -> str:
        raise NotImplementedError

    def reset_with(self, model: mjx.Model, rng: jax.Array) -> State:
        raise NotImplementedError

    def step_with(self, model: mjx.Model, state: State, action: jax.Array) -> State:
        raise NotImplementedError

    # -- pure entry points on the nominal model ------------------------------
    def reset(self, rng: jax.Array) -> State:
        """Reset with the nominal model (see `reset_with`)."""
        return self.reset_with(self._mjx_model, rng)

    def step(self, state: State, action: jax.Array) -> State:
        """Advance one control period ctrl_dt with the nominal model (see `step_with`)."""
        return self.step_with(self._mjx_model, state, action)

    # -- helpers ------------------------------------------------------------
    def sensor(self, data: mjx.Data, name: str) -> jax.Array:
        """The named sensor's reading from `data.sensordata`, shape (dim,)."""
        try:
            adr, dim = self._sensors[name]
        except KeyError:
            raise KeyError(f"{self.name} has no sensor {name!r}; it has {sorted(self._sensors)}") from None
        return data.sensordata[..., adr : adr + dim]

    def make_data(self, model: mjx.Model, qpos: jax.Array | None = None) -> mjx.Data:
        """Fresh MJX data at `qpos` (default qpos0), forward-propagated so sensors are valid. One compiled
        program even when called outside `jit` (run eagerly, MJX's forward pass dispatches hundreds of ops)."""
        return _forward_data(model, qpos)

    def substep(self, model: mjx.Model, data: mjx.Data, ctrl_fn) -> mjx.Data:
        """Run `n_substeps` physics steps; `ctrl_fn(data) -> (ctrl, qfrc_applied)` each substep."""

        def body(d, _):
            ctrl, qfrc = ctrl_fn(d)
            d = d.replace(ctrl=ctrl, qfrc_applied=qfrc)
            return mjx.step(model, d), None

        data, _ = jax.lax.scan(body, data, None, length=self._n_substeps)
        return data

    @property
    def config(self) -> Any:
        return self._config

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return float(self._config.ctrl_dt)

    @property
    def n_substeps(self) -> int:
        return self._n_substeps

    @property
    def sensor_names(self) -> list[str]:
        return list(self._sensors)

    @property
    def observation_size(self) -> int:
        state = jax.eval_shape(self.reset, jax.random.PRNGKey(0))
        return int(state.obs.shape[-1])

    @property
    def action_size(self) -> int:
        return int(self._mj_model.nu)

    def done_if_diverged(self, data: mjx.Data) -> jax.Array:
        """1.0 where the physics state holds NaN/inf or absurd velocities, else 0.0."""
        bad = ~jnp.all(jnp.isfinite(data.qpos)) | ~jnp.all(jnp.isfinite(data.qvel))
        bad = bad | jnp.any(jnp.abs(data.qvel) > 1e3)
        return bad.astype(jnp.float32)


@jax.jit
def _forward_data(model: mjx.Model, qpos: jax.Array | None) -> mjx.Data:
    data = mjx.make_data(model)
    if qpos is not None:
        data = data.replace(qpos=jnp.asarray(qpos, data.qpos.dtype))
    return mjx.forward(model, data)

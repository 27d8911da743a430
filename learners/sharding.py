"""Spread learners over devices with JAX's own machinery: a 1-D `Mesh`, `NamedSharding`, GSPMD.

The code of a learner does not change: arrays with a leading batch axis (MAML's task axis, seeds, PPO's
environments) are placed with `PartitionSpec("batch")`, everything else is replicated, and `jit` partitions
the program; the outer gradient's mean over tasks, or PPO's over environments, becomes a cross-device
reduction. On one device every sharding is trivial, so the same calls run unchanged.

Several hosts: call `jax.distributed.initialize()` in every process first (see docs/scale_out.md); `jax.devices()`
then lists all hosts' devices and `device_mesh()` spans them.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "batch"


def device_mesh(n_devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first `n_devices` devices (all by default), axis name "batch"."""
    devices = jax.devices()
    n = len(devices) if n_devices is None else n_devices
    if not 1 <= n <= len(devices):
        raise ValueError(f"asked for {n} devices, {len(devices)} available ({jax.default_backend()})")
    return Mesh(np.array(devices[:n]), (AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P(AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def shard_batch(tree, mesh: Mesh):
    """Place every leaf split along its leading axis (which must divide by the device count)."""
    n = mesh.devices.size
    for x in jax.tree.leaves(tree):
        if np.ndim(x) == 0 or np.shape(x)[0] % n:
            raise ValueError(f"leading axis {np.shape(x)[:1]} does not divide over {n} devices: "
                             "choose a batch (tasks, seeds, environments) that is a multiple of the device count")
    return jax.device_put(tree, batch_sharding(mesh))


def maml_over_devices(maml, mesh: Mesh):
    """The same MAML with each outer epoch's task axis split over `mesh` (meta-batch ÷ devices each)."""
    return dataclasses.replace(maml, episode_sharding=batch_sharding(mesh))


def ppo_state_shardings(ts, mesh: Mesh):
    """Shardings of a PPO/Q-PPO TrainState: per-environment leaves split, the rest replicated."""
    split = batch_sharding(mesh)
    rep = replicated(mesh)
    out = jax.tree.map(lambda _: rep, ts)
    env = jax.tree.map(lambda _: split, ts.env_state)
    return out.replace(env_state=env, ep_return=split, last_return=split)


def ppo_over_devices(ppo, ts, mesh: Mesh):
    """(ts placed on `mesh`, iterate(ts, n) jitted to keep that placement): environments split over devices,
    parameters replicated; gradients are averaged over all environments by the partitioned program."""
    if ppo.config.num_envs % mesh.devices.size:
        raise ValueError(f"num_envs = {ppo.config.num_envs} does not divide over {mesh.devices.size} devices")
    sh = ppo_state_shardings(ts, mesh)
    step = jax.jit(ppo.iterate, static_argnums=1, in_shardings=(sh,), out_shardings=(sh, replicated(mesh)))
    return jax.device_put(ts, sh), step

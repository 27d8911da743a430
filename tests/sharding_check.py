"""Run with XLA_FLAGS=--xla_force_host_platform_device_count=8: sharded results equal the 1-device ones.

Prints one line per check, `name max_abs_diff`; tests/test_sharding.py runs it in a subprocess (the device
count must be set before jax starts).
"""

import jax
import jax.numpy as jnp
import numpy as np

from learners.maml import make_maml
from learners.ppo import PPOConfig, make_train
from learners.sharding import device_mesh, maml_over_devices, ppo_over_devices, shard_batch
from tasks.rl import make
from tests.test_maml import CFG, mlp, mlp_init, sinusoid_tasks


def diff(a, b):
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in
               zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def main():
    assert len(jax.devices()) == 8, jax.devices()
    # PPO: environments split over 1, 2, 8 devices
    ppo = make_train(PPOConfig(num_envs=8, num_steps=16, total_timesteps=8 * 16 * 3), make("cartpole"))
    ts0 = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    ref, _ = jax.jit(ppo.iterate, static_argnums=1)(ts0, 3)
    for n in (8,):
        ts, step = ppo_over_devices(ppo, ts0, device_mesh(n))
        out, _ = step(ts, 3)
        assert len(out.env_state.obs.sharding.device_set) == n
        print(f"ppo_{n}_devices {diff(out.params, ref.params):.3g}")
    # the recipes' host loop with a mesh (exolab rl --devices 8)
    from learners.ppo import run_loop

    looped, _ = run_loop(ppo, jax.random.PRNGKey(0), chunk=3, mesh=device_mesh(8))
    assert len(looped.env_state.obs.sharding.device_set) == 8
    print(f"ppo_run_loop_8_devices {diff(looped.params, ref.params):.3g}")
    # MAML: an 8-task meta-batch split over 8 devices
    ts = sinusoid_tasks()
    maml = make_maml(CFG, mlp)
    state = maml.init(mlp_init(jax.random.PRNGKey(0)))
    args = (ts, jnp.arange(30), jnp.arange(5), jax.random.PRNGKey(1))
    ref, _ = jax.jit(maml.outer_step)(state, *args)
    out, _ = jax.jit(maml_over_devices(maml, device_mesh(8)).outer_step)(state, *args)
    print(f"maml_tasks_8_devices {diff(out.params, ref.params):.3g}")
    # seeds split over devices: 8 restarts, one per device
    keys = jax.random.split(jax.random.PRNGKey(2), 8)
    states = jax.vmap(lambda k: maml.init(mlp_init(k)))(keys)
    step = jax.jit(jax.vmap(maml.outer_step, in_axes=(0, None, None, None, 0)))
    ref, _ = step(states, ts, args[1], args[2], keys)
    out, _ = step(shard_batch(states, device_mesh(8)), ts, args[1], args[2], shard_batch(keys, device_mesh(8)))
    assert len(jax.tree.leaves(out.params)[0].sharding.device_set) == 8
    print(f"maml_seeds_8_devices {diff(out.params, ref.params):.3g}")
    # the recipes' host loop with a mesh (exolab personalize/sweep --devices 8): 8 seeds, one per device
    from learners.meta_train import train
    from tests.test_maml import _pools

    pools, norm = _pools(ts, 8)
    p0 = jax.vmap(mlp_init)(keys)
    ref, _ = train(maml, p0, ts, pools, norm, keys, epochs=2, eval_every=2)
    out, _ = train(maml, p0, ts, pools, norm, keys, epochs=2, eval_every=2, mesh=device_mesh(8))
    assert len(jax.tree.leaves(out.params)[0].sharding.device_set) == 8
    print(f"meta_train_seeds_8_devices {diff(out.params, ref.params):.3g}")


if __name__ == "__main__":
    main()

"""Every robot: jitted reset/step, vmapped over a batch, shapes, no NaN, no retracing."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_models import State

BATCH, STEPS = 4, 20
# random actions span most of each robot's command range (units as in each module's docstring)
ACTION_BOUNDS = {
    "exo3": (-40.0, 40.0),
    "elbow1": (-1.0, 1.0),
    "fes_elbow": (0.0, 400.0),
    "laparoscope": (-0.3, 0.3),
    "diffdrive": (-6.0, 6.0),
}


def _rollout(robot):
    def one(key):
        k_reset, k_act = jax.random.split(key)
        s = robot.reset(k_reset)
        lo, hi = ACTION_BOUNDS[robot.name]
        acts = jax.random.uniform(k_act, (STEPS, robot.action_size), minval=lo, maxval=hi)

        def body(s, a):
            s = robot.step(s, a)
            return s, (s.obs, s.reward, s.done)

        return jax.lax.scan(body, s, acts)

    return jax.jit(jax.vmap(one))


def test_reset_step_batched_shapes_and_finite(any_robot):
    robot = any_robot
    keys = jax.random.split(jax.random.PRNGKey(0), BATCH)
    final, (obs, rew, done) = _rollout(robot)(keys)
    assert isinstance(final, State)
    assert obs.shape == (BATCH, STEPS, robot.observation_size)
    assert rew.shape == (BATCH, STEPS) and done.shape == (BATCH, STEPS)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    assert not np.any(done), f"{robot.name} diverged under random actions"
    for k, v in final.metrics.items():
        assert v.shape == (BATCH,), k
    assert any(k.startswith("reward/") for k in final.metrics)
    assert final.obs.dtype == jnp.float32


def test_step_does_not_retrace(any_robot):
    robot = any_robot
    chex.clear_trace_counter()
    s = jax.jit(robot.reset)(jax.random.PRNGKey(1))

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(s, a):
        return robot.step(s, a)

    a = jnp.zeros(robot.action_size, jnp.float32)
    s = step(s, a)
    s = step(s, a + 0.1)
    s = step(s, a + 0.2)
    assert np.all(np.isfinite(s.obs))


def test_sensors_are_named():
    from conftest import robot_for

    robot = robot_for("exo3")
    assert {"enc_elbow_flexion", "gyro_biceps", "gyro_delt_med", "gyro_delt_ant"} <= set(robot.sensor_names)
    data = jax.eval_shape(robot.reset, jax.random.PRNGKey(0)).data
    with pytest.raises(KeyError, match="has no sensor"):
        jax.eval_shape(lambda d: robot.sensor(d, "emg"), data)

"""Every robot: jitted reset/step, vmapped over a batch, shapes, no NaN, no retracing."""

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


def test_step_keeps_the_state_type_so_jit_never_retraces(any_robot):
    """jit retraces when an argument's tree structure, shape, dtype or weak type changes; a step whose output
    state differs from its input in any of them would recompile every control tick. Checked on the traced
    types (jax.eval_shape), so no program is compiled here: the batched rollout above runs the step."""
    robot = any_robot
    s0 = jax.eval_shape(robot.reset, jax.random.PRNGKey(1))
    a = jax.ShapeDtypeStruct((robot.action_size,), jnp.float32)
    s1 = jax.eval_shape(robot.step, s0, a)
    s2 = jax.eval_shape(robot.step, s1, a)
    kind = lambda x: (x.shape, x.dtype, x.weak_type)  # noqa: E731
    for s in (s1, s2):
        assert jax.tree.structure(s) == jax.tree.structure(s0)
        assert jax.tree.map(kind, s) == jax.tree.map(kind, s0), robot.name


def test_sensors_are_named():
    from conftest import robot_for

    robot = robot_for("exo3")
    assert {"enc_elbow_flexion", "gyro_biceps", "gyro_delt_med", "gyro_delt_ant"} <= set(robot.sensor_names)
    data = jax.eval_shape(robot.reset, jax.random.PRNGKey(0)).data
    with pytest.raises(KeyError, match="has no sensor"):
        jax.eval_shape(lambda d: robot.sensor(d, "emg"), data)

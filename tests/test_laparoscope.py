"""laparoscope: kinematics about the RCM, velocity control, reachable targets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import robot_for

from mjx_models import laparoscope as L


@pytest.fixture(scope="module")
def robot():
    return robot_for("laparoscope")


def test_analytic_kinematics_match_mjx_and_the_rcm_stays_fixed(robot):
    qs = jax.random.uniform(jax.random.PRNGKey(0), (16, 3), minval=jnp.array([-0.7, -0.7, 0.0]),
                            maxval=jnp.array([0.7, 0.7, 0.15]))
    tip = jax.jit(jax.vmap(lambda q: robot.sensor(robot.make_data(robot.mjx_model, q), "tip_position")))(qs)
    np.testing.assert_allclose(np.asarray(tip), np.asarray(L.tip_position(qs)), atol=1e-5)
    depth = np.linalg.norm(np.asarray(tip) - L.RCM, axis=-1)
    np.testing.assert_allclose(depth, robot.config.tip_offset_m + np.asarray(qs[:, 2]), atol=1e-5)


def test_velocity_control_tracks_commands_and_clips(robot):
    @jax.jit
    def run(cmd):
        s = robot.reset(jax.random.PRNGKey(0))

        def body(s, _):
            s = robot.step(s, cmd)
            return s, s.data.qvel

        return jax.lax.scan(body, s, None, length=25)

    s, qvel = run(jnp.array([0.2, -0.3, 0.03]))
    np.testing.assert_allclose(np.asarray(qvel[-1]), [0.2, -0.3, 0.03], rtol=0.05, atol=2e-3)
    assert s.obs.shape == (9,)
    s, qvel = run(jnp.array([5.0, 0.0, 1.0]))
    np.testing.assert_allclose(np.asarray(s.obs[6:]), [0.5, 0.0, 0.05], rtol=1e-6)


def test_targets_are_reachable_and_joint_control_reaches_them(robot):
    @jax.jit
    def run(key):
        s = robot.reset(key)

        def body(s, _):
            return robot.step(s, 3.0 * (s.info["target_qpos"] - s.data.qpos)), None

        return jax.lax.scan(body, s, None, length=250)[0].metrics["distance"]

    dist = np.asarray(jax.vmap(run)(jax.random.split(jax.random.PRNGKey(1), 8)))
    assert np.all(dist < 0.015), dist

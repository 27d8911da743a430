"""diffdrive: unicycle kinematics from wheel speeds, obstacle placement and collision sensing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import robot_for


@pytest.fixture(scope="module")
def robot():
    return robot_for("diffdrive", n_obstacles=4)


def _driver(robot, steps):
    def f(key, wheels):
        s = robot.reset(key)

        def body(s, _):
            s = robot.step(s, wheels)
            return s, (s.obs, s.metrics["collision"])

        return jax.lax.scan(body, s, None, length=steps)

    return jax.jit(jax.vmap(f, in_axes=(0, None)))


def test_wheel_speeds_give_unicycle_motion():
    robot = robot_for("diffdrive")
    c = robot.config
    drive = _driver(robot, 40)
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    _, (obs, _) = drive(keys, jnp.array([5.0, 5.0]))
    v = np.asarray(obs[:, -1, 4])
    np.testing.assert_allclose(v, 5.0 * c.wheel_radius_m, rtol=0.03)
    _, (obs, _) = drive(keys, jnp.array([-3.0, 3.0]))
    np.testing.assert_allclose(np.asarray(obs[:, -1, 5]), 6.0 * c.wheel_radius_m / c.track_m, rtol=0.03)
    assert np.all(np.linalg.norm(np.asarray(obs[:, -1, :2]), axis=-1) < 0.01), "spins in place"


def test_obstacles_placed_clear_of_start_and_collisions_sensed(robot):
    keys = jax.random.split(jax.random.PRNGKey(3), 16)
    final, (obs, coll) = _driver(robot, 100)(keys, jnp.array([6.0, 6.0]))
    obs, coll = np.asarray(obs), np.asarray(coll)
    assert np.all(np.isfinite(obs))
    assert np.all(obs[:, 0, -4:] > 0.1), "no obstacle on the start"
    hit = coll.any(axis=1)
    assert hit.any() and not hit.all(), "driving straight hits an obstacle in some episodes only"
    clear = obs[:, :, -4:].min(axis=-1)
    np.testing.assert_array_equal(coll > 0, clear < 0)
    assert clear.min() > -0.05, "the bumper does not pass through obstacles"

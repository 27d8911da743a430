"""exo3: passive arm falls, gravity compensation holds, PD tracks a step, users batch, PD-gain gradient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jacfwd_and_fd, robot_for

from mjx_models import exo3

HOLD = np.deg2rad([60.0, 20.0, 45.0]).astype(np.float32)


@pytest.fixture(scope="module")
def robot():
    return robot_for("exo3")


@pytest.fixture(scope="module")
def closed_loop(robot):
    """rollout(q_start, q_ref, kp, kd, mode, gravity_scale) -> qpos (T, 3).

    mode 0 passive, 1 PD; gravity_scale scales the gravity the controller's model compensates.
    """

    @jax.jit
    def run(q_start, q_ref, kp, kd, mode, gravity_scale=1.0):
        m = robot.mjx_model
        m_ctrl = m.tree_replace({"opt.gravity": m.opt.gravity * gravity_scale})
        s = robot.reset(jax.random.PRNGKey(0))
        s = s.replace(data=robot.make_data(m, q_start))
        gains = exo3.PDGains(kp=kp, kd=kd)

        def body(s, _):
            a = mode * robot.pd_control(m, s, q_ref, gains=gains, gravity_model=m_ctrl)
            s = robot.step(s, a)
            return s, s.data.qpos

        return jax.lax.scan(body, s, None, length=750)[1]

    return run


def test_passive_arm_falls_and_gravity_compensation_holds(robot, closed_loop):
    g = robot.default_gains()
    passive = np.rad2deg(closed_loop(HOLD, HOLD, g.kp, g.kd, 0.0))
    assert passive[-1, 0] < 20.0, "an unpowered arm must fall from 60° shoulder flexion"
    held = np.rad2deg(closed_loop(HOLD, HOLD, g.kp, g.kd, 1.0))
    # pressure starts at zero and builds through the delay and lag: a brief sag, then a hold
    assert np.max(np.abs(held[-250:] - np.rad2deg(HOLD))) < 0.5, "PD + gravity compensation must hold the pose"
    assert np.max(np.abs(held - np.rad2deg(HOLD))) < 10.0
    no_ff = np.rad2deg(closed_loop(HOLD, HOLD, g.kp, g.kd, 1.0, 0.0))
    assert np.abs(no_ff[-1, 0] - 60.0) > 10 * np.abs(held[-1, 0] - 60.0) + 2.0, "without feed-forward PD sags"


def test_pd_tracks_a_step(robot, closed_loop):
    g = robot.default_gains()
    start = np.deg2rad([0.0, 0.0, 10.0]).astype(np.float32)
    q = np.rad2deg(closed_loop(start, HOLD, g.kp, g.kd, 1.0))
    assert np.max(np.abs(q[-1] - np.rad2deg(HOLD))) < 1.0
    assert np.all(q[:, 0].max() > 55.0)


def test_gravity_torque_matches_hanging_and_horizontal(robot):
    m = robot.mjx_model
    gravity = jax.jit(lambda q: robot.gravity_torque(m, robot.make_data(m), q))
    tau0 = np.asarray(gravity(jnp.zeros(3)))
    tau90 = np.asarray(gravity(jnp.deg2rad(jnp.array([90.0, 0.0, 0.0]))))
    np.testing.assert_allclose(tau0, 0.0, atol=1e-5)
    seg = exo3.arm_segments(1.72, 70.0)
    ua, fa, ha = seg["upper_arm"], seg["forearm"], seg["hand"]
    # arm horizontal, elbow straight: static moment of human segments + exo cuffs about the shoulder
    moment = (
        ua["mass"] * ua["com"] + 0.3 * ua["length"] / 2
        + fa["mass"] * (ua["length"] + fa["com"]) + 0.2 * (ua["length"] + fa["length"] / 2)
        + ha["mass"] * (ua["length"] + fa["length"] + ha["com"])
    ) * 9.81
    np.testing.assert_allclose(abs(tau90[0]), moment, rtol=1e-3)


def test_users_batch_vmaps_and_heavier_users_need_more_torque(robot):
    heights, masses = np.array([156.0, 172.0, 186.0]), np.array([48.0, 70.0, 92.0])
    model, in_axes = exo3.users(robot, heights, masses, load_kg=[0.0, 1.0, 2.0])
    q = jnp.deg2rad(jnp.array([90.0, 0.0, 0.0]))
    tau = jax.jit(jax.vmap(lambda m: robot.gravity_torque(m, robot.make_data(m), q), in_axes=(in_axes,)))(model)
    assert tau.shape == (3, 3)
    assert np.all(np.diff(np.abs(np.asarray(tau[:, 0]))) > 0)

    def roll(m, key):
        s = robot.reset_with(m, key)

        def body(s, _):
            s = robot.step_with(m, s, robot.pd_control(m, s, q))
            return s, s.obs

        return jax.lax.scan(body, s, None, length=50)[1]

    obs = jax.jit(jax.vmap(roll, in_axes=(in_axes, 0)))(model, jax.random.split(jax.random.PRNGKey(0), 3))
    assert obs.shape == (3, 50, robot.observation_size) and np.all(np.isfinite(obs))
    gyro = np.asarray(obs[:, :, 6:9])
    assert np.abs(gyro).max() > 5.0 and np.abs(gyro).max() <= 250.0, "gyros see the motion, saturate at ±250 dps"


def test_users_rejects_bad_units(robot):
    with pytest.raises(ValueError, match="centimetres"):
        exo3.users(robot, [1.72], [70.0])


def test_pd_gain_gradient_matches_finite_differences(robot):
    """Forward mode through 100 steps (the joint limits' solver loop blocks reverse mode)."""
    m = robot.mjx_model
    start = np.deg2rad([0.0, 0.0, 10.0]).astype(np.float32)
    q_ref = jnp.asarray(np.deg2rad([30.0, 10.0, 40.0]), jnp.float32)

    def loss(p):
        gains = exo3.PDGains(kp=p[:3], kd=p[3:])
        s = robot.reset(jax.random.PRNGKey(0))
        s = s.replace(data=robot.make_data(m, start))

        def body(s, _):
            s = robot.step(s, robot.pd_control(m, s, q_ref, gains=gains))
            return s, jnp.sum((s.data.qpos - q_ref) ** 2)

        return jnp.mean(jax.lax.scan(body, s, None, length=100)[1])

    p0 = np.array([32.0, 32.0, 32.0, 4.5, 4.5, 4.5], np.float32)
    grad, fd = jacfwd_and_fd(loss, p0, eps=0.02 * p0)
    np.testing.assert_allclose(grad, fd, rtol=0.02, atol=1e-3 * np.abs(fd).max())
    assert np.all(grad[:3] < 0), "stiffer gains reduce a reach's tracking error"

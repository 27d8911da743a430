"""elbow1: the control stack's pure functions, transparency physics, admittance-parameter gradient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal
from conftest import jacfwd_and_fd, robot_for

from mjx_models import elbow1 as E


@pytest.fixture(scope="module")
def robot():
    return robot_for("elbow1")


def test_admittance_filter_equals_scipy_bilinear_discretisation():
    M, D, T = 0.199, 0.01, 0.002
    num, den, _ = scipy.signal.cont2discrete(([1.0], [M, D]), T, method="bilinear")
    tau = np.random.default_rng(0).normal(size=400)
    expected = scipy.signal.lfilter(num.ravel(), den, tau)
    params = E.AdmittanceParams(M=jnp.float32(M), D=jnp.float32(D))

    def body(carry, t):
        w, tp = carry
        w = E.admittance_filter_step(params, w, tp, t, T)
        return (w, t), w

    _, omega = jax.lax.scan(body, (jnp.float32(0), jnp.float32(0)), jnp.asarray(tau, jnp.float32))
    np.testing.assert_allclose(np.asarray(omega), expected, rtol=1e-3, atol=1e-5)


def test_default_admittance_and_simple_inverse_dynamics_use_the_studys_constants():
    p = E.default_admittance(1.1)
    np.testing.assert_allclose([float(p.M), float(p.D)], [0.1 + 0.09 * 1.1, 0.01], rtol=1e-6)
    np.testing.assert_allclose(float(E.inverse_dynamics_simple(2.0, 1.1)), (0.21 + 0.099) * 2.0, rtol=1e-6)


def test_safety_clamps_velocity_and_stops_at_limits():
    lo, hi = np.deg2rad(10), np.deg2rad(110)
    assert float(E.safety(9.0, 1.0)) == pytest.approx(4.7)
    assert float(E.safety(-9.0, 1.0)) == pytest.approx(-4.7)
    assert float(E.safety(1.0, hi + 0.01)) == 0.0 and float(E.safety(-1.0, hi + 0.01)) == -1.0
    assert float(E.safety(-1.0, lo - 0.01)) == 0.0 and float(E.safety(1.0, lo - 0.01)) == 1.0
    assert float(E.current_control(E.velocity_loop(10.0, 0.0), 4.0)) == 4.0


def test_full_inverse_dynamics_gravity_matches_mjx(robot):
    """At rest, the model's bias force on the exo joint equals the full ID's gravity term."""
    cfg = robot.config
    model, in_axes = E.payloads(robot, jnp.array([0.0, 1.1]))
    theta = jnp.deg2rad(70.0)

    def bias(m):
        d = robot.make_data(m, jnp.array([theta, theta]))
        return d.qfrc_bias[0]

    got = np.asarray(jax.jit(jax.vmap(bias, in_axes=(in_axes,)))(model))
    want = [float(E.inverse_dynamics_full(cfg, theta, 0.0, 0.0, mp)) for mp in (0.0, 1.1)]
    np.testing.assert_allclose(got, want, rtol=2e-3)


def _transparency(robot, params_vec, on, payload, steps):
    """Mean squared interaction torque (N·m²) of the wearer flexing at 0.5 Hz."""
    c = robot.config
    model, in_axes = E.payloads(robot, jnp.atleast_1d(payload))
    m = jax.tree.map(lambda x, a: x if a is None else x[0], model, in_axes)
    s = robot.reset_with(m, jax.random.PRNGKey(0))
    params = E.AdmittanceParams(M=params_vec[0], D=params_vec[1])

    def body(carry, t):
        s, filt = carry
        ref = jnp.deg2rad(60.0 - 40.0 * jnp.cos(jnp.pi * t))
        own_gravity = 9.81 * c.forearm_mass_kg * c.forearm_com_m * jnp.sin(s.obs[2])
        tau_h = 20.0 * (ref - s.obs[2]) - 1.0 * s.obs[3] + own_gravity
        s = E.with_human_torque(s, tau_h)
        cur, filt = robot.admittance_controller(params, filt, s.obs)
        s = robot.step_with(m, s, on * cur)
        return (s, filt), s.obs[4] ** 2

    return jnp.mean(jax.lax.scan(body, (s, robot.admittance_init()), jnp.arange(steps) * robot.dt)[1])


def test_admittance_control_is_more_transparent_than_none(robot):
    f = jax.jit(lambda on, mp: _transparency(robot, jnp.array([0.1 + 0.09 * mp, 0.01]), on, mp, 1500))
    for mp in (0.0, 1.1):
        assert float(f(1.0, mp)) < 0.7 * float(f(0.0, mp)), f"payload {mp} kg"


def test_admittance_gradient_matches_finite_differences(robot):
    p0 = np.array([0.1, 0.01], np.float32)
    grad, fd = jacfwd_and_fd(lambda p: _transparency(robot, p, 1.0, 0.0, 300), p0, eps=np.array([0.01, 0.005]))
    np.testing.assert_allclose(grad, fd, rtol=0.03, atol=0.01 * np.abs(fd).max())

"""fes_elbow: recruitment, flexion/extension, fatigue, spasm recovery, pulse-width gradient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jacfwd_and_fd, robot_for

from mjx_models import fes_elbow as F


@pytest.fixture(scope="module")
def robot():
    return robot_for("fes_elbow")


@pytest.fixture(scope="module")
def run(robot):
    """run(pw (2,), steps static, spasm_onset) -> (angle (T,) rad, fitness (T, 2))."""

    def f(pw, spasm_onset, steps):
        s = robot.reset(jax.random.PRNGKey(0))

        def body(s, t):
            s = F.with_disturbance(s, F.spasm_torque(t, spasm_onset))
            s = robot.step(s, pw)
            return s, (s.data.qpos[0], s.info["fitness"])

        return jax.lax.scan(body, s, jnp.arange(steps) * robot.dt)[1]

    return jax.jit(f, static_argnums=2)


def test_recruitment_is_monotone_from_zero_to_one():
    pw = jnp.linspace(0, 400, 81)
    r = np.asarray(F.recruitment(pw, 180.0, 40.0))
    assert r[0] == pytest.approx(0.0, abs=1e-6) and r[-1] == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.diff(r) >= 0)


def test_triceps_extends_biceps_flexes_rest_stays(run):
    no_spasm = 1e9
    rest, _ = run(jnp.array([0.0, 0.0]), no_spasm, 40)
    ext, _ = run(jnp.array([0.0, 250.0]), no_spasm, 40)
    flex, _ = run(jnp.array([250.0, 0.0]), no_spasm, 40)
    assert abs(np.rad2deg(float(rest[-1])) - 120.0) < 0.1
    assert np.rad2deg(float(ext[-1])) > 140.0
    assert np.rad2deg(float(flex[-1])) < 100.0
    assert np.all(np.rad2deg(np.asarray(flex)) >= 60.0 - 1.0), "soft joint limit at 60°"


def test_fatigue_lowers_the_angle_under_sustained_stimulation(run):
    phi, fit = run(jnp.array([0.0, 200.0]), 1e9, 400)  # 20 s
    phi = np.rad2deg(np.asarray(phi))
    assert phi[39] - phi[-1] > 2.0 and float(fit[-1, 1]) < 0.8 and float(fit[-1, 0]) == pytest.approx(1.0)


def test_spasm_flexes_then_the_arm_recovers(run):
    base, _ = run(jnp.array([0.0, 200.0]), 1e9, 100)
    spasm, _ = run(jnp.array([0.0, 200.0]), 2.0, 100)
    base, spasm = np.rad2deg(np.asarray(base)), np.rad2deg(np.asarray(spasm))
    assert base[45] - spasm[45] > 5.0, "the spasm pulls the elbow into flexion"
    assert abs(base[99] - spasm[99]) < 1.0, "2 s later the arm is back near its stimulated angle"


def test_pulse_width_gradient_matches_finite_differences(robot):
    def loss(pw):
        s = robot.reset(jax.random.PRNGKey(0))

        def body(s, _):
            s = robot.step(s, pw)
            return s, s.data.qpos[0]

        return jnp.mean(jax.lax.scan(body, s, None, length=30)[1])

    p0 = np.array([120.0, 220.0], np.float32)
    grad, fd = jacfwd_and_fd(loss, p0, eps=2.0)
    np.testing.assert_allclose(grad, fd, rtol=0.02)
    assert grad[0] < 0 < grad[1]


def test_voluntary_contraction_activates_the_biceps_from_its_onset(robot):
    def go(onset):
        s = robot.reset(jax.random.PRNGKey(0))

        def body(s, t):
            s = robot.step(F.with_voluntary(s, F.voluntary_drive(t, onset)), jnp.array([0.0, 200.0]))
            return s, (s.data.qpos[0], s.info["activation"])

        return jax.lax.scan(body, s, jnp.arange(80) * robot.dt)[1]

    (base, act0), (phi, act) = jax.jit(go)(1e9), jax.jit(go)(1.7)
    base, phi, act0, act = (np.asarray(x) for x in (base, phi, act0, act))
    on = 34  # 1.7 s
    np.testing.assert_array_equal(base[:on], phi[:on])
    assert np.all(act[:on, 0] == 0) and act[on + 2, 0] > 0.1 and act[:, 0].max() > 0.5
    assert act[on + 4, 1] > act0[on + 4, 1], "with some triceps co-activation"
    assert np.rad2deg(base[on + 8] - phi[on + 8]) > 5.0, "the biceps-led contraction flexes the elbow"
    assert abs(np.rad2deg(base[-1] - phi[-1])) < 1.0, "and the arm comes back once the subject relaxes"


def test_second_subject_differs_and_still_reaches_the_targets():
    other = F.FesElbow(F.second_subject())

    def final(robot, pw):
        s = robot.reset(jax.random.PRNGKey(0))
        return np.rad2deg(float(jax.lax.scan(lambda s, _: (robot.step(s, pw), None), s, None, length=40)[0]
                                .data.qpos[0]))

    one, two = robot_for("fes_elbow"), other
    assert abs(final(one, jnp.array([0.0, 230.0])) - final(two, jnp.array([0.0, 230.0]))) > 5.0
    assert final(two, jnp.array([0.0, 400.0])) > 162.0 and final(two, jnp.array([400.0, 0.0])) < 100.0

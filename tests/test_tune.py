"""learners.tune: the tuner on toy problems, its stability guard, and gradients of the two tuning objectives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jacfwd_and_fd, robot_for

from learners import tune as TU
from mjx_models import elbow1 as E
from mjx_models import exo3 as X
from tasks import step_response as S
from tasks import transparency as T


def _quadratic(params, cond):
    """Minimum at params["x"] = cond["target"]; loss 0 there."""
    return jnp.sum((params["x"] - cond["target"]) ** 2), {}


@pytest.mark.parametrize("mode", ["forward", "reverse"])
def test_shared_tuning_finds_the_mean_of_the_conditions(mode):
    conds = {"target": jnp.array([[1.0, -2.0], [3.0, 0.0]])}
    r = TU.tune(_quadratic, {"x": jnp.zeros(2)}, conds, TU.TuneConfig(steps=200, lr=0.1, mode=mode, chunk=50))
    np.testing.assert_allclose(r.params["x"], [2.0, -1.0], atol=1e-2)
    assert r.history["loss"].shape == (200,) and bool(jnp.all(r.history["accepted"]))
    assert float(r.history["loss"][-1]) < 0.5 * float(r.initial_loss)


def test_per_condition_tuning_solves_each_condition():
    conds = {"target": jnp.array([[1.0, -2.0], [3.0, 0.0], [-1.0, 4.0]])}
    cfg = TU.TuneConfig(steps=200, lr=0.1, per_condition=True, chunk=50)
    r = TU.tune(_quadratic, {"x": jnp.zeros(2)}, conds, cfg)
    np.testing.assert_allclose(r.params["x"], conds["target"], atol=1e-2)
    assert r.history["loss"].shape == (3, 200) and r.initial_loss.shape == (3,)


def test_diverging_steps_are_rejected_and_reported():
    """The loss pulls x towards 3, but the 'rollout' diverges for x > 1: the tuner stops at the edge."""

    def obj(params, cond):
        x = params["x"]
        return (x - 3.0) ** 2, {"diverged": x > 1.0}

    r = TU.tune(obj, {"x": jnp.float32(0.0)}, {"c": jnp.zeros(1)}, TU.TuneConfig(steps=60, lr=0.3))
    assert float(r.params["x"]) <= 1.0 and float(r.params["x"]) > 0.5
    assert int(r.rejected_steps) > 0
    assert float(r.history["scale"][-1]) < 1.0


def test_non_finite_loss_counts_as_diverged_and_bad_start_is_an_error():
    def obj(params, cond):
        return jnp.where(params["x"] > 1.0, jnp.nan, (params["x"] - 3.0) ** 2), {}

    r = TU.tune(obj, {"x": jnp.float32(0.0)}, {"c": jnp.zeros(1)}, TU.TuneConfig(steps=40, lr=0.3))
    assert np.isfinite(float(r.params["x"])) and int(r.rejected_steps) > 0
    with pytest.raises(ValueError, match="initial parameters' rollout diverges"):
        TU.tune(obj, {"x": jnp.float32(2.0)}, {"c": jnp.zeros(1)}, TU.TuneConfig(steps=5))


def test_bad_configuration_and_conditions_are_clear_errors():
    with pytest.raises(ValueError, match="mode"):
        TU.TuneConfig(mode="sideways")
    with pytest.raises(ValueError, match="leading"):
        TU.tune(_quadratic, {"x": jnp.zeros(2)}, {"target": jnp.zeros((2, 2)), "other": jnp.zeros(3)})


# -- the elbow1 transparency objective ---------------------------------------------------------------
_SHORT = T.Protocol(cycles=1, period_s=0.6)


@pytest.fixture(scope="module")
def elbow():
    return robot_for("elbow1")


def _elbow_obj(robot):
    def obj(raw, cond):
        prm = E.AdmittanceParams(M=jax.nn.softplus(raw[0]), D=jax.nn.softplus(raw[1]))
        return T.objective(T.rollout(robot, prm, cond, _SHORT, ff_gain=raw[2]), _SHORT)

    return obj


def test_transparency_gradient_matches_finite_differences(elbow):
    cond = {"payload_kg": jnp.float32(1.1), "control_on": jnp.float32(1.0)}
    obj = _elbow_obj(elbow)
    raw = np.array([np.log(np.expm1(0.2)), np.log(np.expm1(0.05)), 0.5], np.float32)
    grad, fd = jacfwd_and_fd(lambda r: obj(r, cond)[0], raw, eps=np.array([0.02, 0.02, 0.02]))
    np.testing.assert_allclose(grad, fd, rtol=0.05, atol=0.02 * np.abs(fd).max())


def test_tuning_the_admittance_beats_the_hand_tuned_filter(elbow):
    """A tiny tuning (one short flexion-extension, 2 payloads, 15 steps) lowers the RMS interaction torque
    of the document's M = 0.1 + 0.09·m_p, D = 0.01 by at least 15 % on both payloads."""
    conds = T.conditions([0.0, 1.1])
    inv = lambda y: float(np.log(np.expm1(y)))  # noqa: E731
    raw0 = jnp.array([inv(0.15), inv(0.01), 1.0], jnp.float32)
    r = TU.tune(_elbow_obj(elbow), raw0, conds, TU.TuneConfig(steps=15, lr=0.15, per_condition=True, chunk=15))
    hand = jax.jit(jax.vmap(lambda m, c: T.transparency(T.rollout(elbow, E.default_admittance(m), c, _SHORT))))
    before = np.asarray(hand(conds["payload_kg"], conds))
    after = np.asarray(r.aux["rms_nm"])
    assert np.all(after < 0.85 * before), (before, after)
    assert np.all(np.isfinite(after)) and not bool(jnp.any(r.aux["diverged"]))


# -- the exo3 step-response objective -----------------------------------------------------------------
def test_step_response_metrics_on_a_known_trace():
    p = S.Protocol(start_deg=(0.0, 0.0, 0.0), step_deg=10.0, duration_s=1.0)
    dt = 0.01
    t = (np.arange(100) + 1) * dt
    resp = np.where(t < 0.2, t / 0.2 * 1.1, np.where(t < 0.4, 1.1 - (t - 0.2) / 0.2 * 0.1, 1.0))  # 10 % overshoot
    q = np.deg2rad(10.0 * np.stack([resp, np.minimum(t / 0.1, 1.0), np.minimum(t / 0.9, 0.9)], axis=1))
    m = S.metrics(jnp.asarray(q, jnp.float32), jnp.deg2rad(jnp.full(3, 10.0)), dt, p)
    np.testing.assert_allclose(m["overshoot_pct"], [10.0, 0.0, 0.0], atol=0.2)
    np.testing.assert_allclose(m["settling_s"][:2], [0.31, 0.1], atol=0.015)
    assert float(m["settling_s"][2]) == pytest.approx(1.0)  # never within 5 % of the target
    assert m["meets"].tolist() == [False, True, False]


def test_pd_gain_gradient_matches_finite_differences():
    robot = robot_for("exo3")
    p = S.Protocol(duration_s=0.2)
    cond = {"height_cm": jnp.float32(172.0), "mass_kg": jnp.float32(70.0)}

    def loss(v):
        q, q_ref = S.rollout(robot, X.PDGains(kp=32.0 * jnp.exp(v[:3]), kd=4.5 * jnp.exp(v[3:])), cond, p)
        return S.objective(q, q_ref, robot.dt, p)[0]

    grad, fd = jacfwd_and_fd(loss, np.zeros(6, np.float32), eps=0.02)
    np.testing.assert_allclose(grad, fd, rtol=0.05, atol=0.02 * np.abs(fd).max())


def test_cli_rejects_a_bad_job_with_a_clear_error(capsys, tmp_path):
    from exolab.cli import main

    assert main(["tune", "--robot", "elbow1", "--steps", "0", "--out", str(tmp_path)]) == 2
    assert "steps (0)" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("robot, files", [
    ("exo3", ("loss_history.png", "step_responses.png")),
    ("elbow1", ("loss_history.png", "interaction_torque.png", "torque_prediction.png", "payload_confusion.png",
                "elbow_int8.h")),
])
def test_cli_tune_end_to_end(robot, files, tmp_path, capsys):
    import json

    from exolab.cli import main

    assert main(["tune", "--robot", robot, "--steps", "3", "--tune-cycles", "1", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["robot"] == robot and r["rows"]
    assert all(np.isfinite(x.get("rms_interaction_nm", x.get("overshoot_pct"))) for x in r["rows"])
    for f in ("summary.md", *files):
        assert (tmp_path / f).stat().st_size > 0
    assert "|" in capsys.readouterr().out

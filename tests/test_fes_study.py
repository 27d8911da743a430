"""The FES study's protocol (S3): Table 1 measures, its budget and policy, the evaluation path, the spasm, the
learned arm model's open-loop validation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exolab.rl import config_for, evaluate, format_summary
from learners.networks.policies import make_ppo_networks
from learners.ppo import make_inference_fn, make_train
from tasks.rl.fes_arm_model import (
    FitConfig,
    acquire,
    fit_arm_model,
    held_out_sequences,
    next_history,
    open_loop_error,
)
from tasks.rl.fes_reach import (
    SETTLING_BAND_DEG,
    SPASM_ONSET_S,
    TEST_TARGETS_DEG,
    FesReach,
    rollout,
    table1_metrics,
)

DT = 0.05


def _reach():
    """61 samples: 120° → 140° in 10 steps of 2° (40°/s), held at 140.4°, out of the 1° band once at 2.5 s."""
    ang = np.full(61, 140.4)
    ang[:11] = np.linspace(120.0, 140.0, 11)
    ang[50] = 141.5
    vel = np.zeros(61)
    vel[1:11] = 40.0
    pw = np.zeros((60, 2))
    pw[:, 0] = 100.0
    pw[51:, 1] = 300.0
    return ang, vel, pw


def test_table1_measures_by_the_studys_definitions():
    ang, vel, pw = _reach()
    m = table1_metrics(ang, vel, 140.0, DT, pw_us=pw)
    assert SETTLING_BAND_DEG == 1.0
    assert m["settling_s"] == pytest.approx(51 * DT)  # reaches and stays within 1° from sample 51 on
    assert m["abs_error_deg"] == pytest.approx(0.4)  # the final |φ − φ*|
    assert m["smoothness"] == pytest.approx(10 * 40.0 / 52 / 40.0)  # over samples 0..51, [0, t_set]
    assert (m["hold_biceps_us"], m["hold_triceps_us"]) == pytest.approx((100.0, 300.0))  # from t_set on
    # a 2° band would have settled at 0.45 s
    assert table1_metrics(ang, vel, 140.0, DT, band_deg=2.0)["settling_s"] == pytest.approx(9 * DT)


def test_table1_unsettled_and_already_settled():
    ang, vel, pw = _reach()
    ang[-1] = 138.5  # the last sample outside the band: never settled
    m = table1_metrics(ang, vel, 140.0, DT, pw_us=pw)
    assert np.isnan(m["settling_s"]) and np.isnan(m["smoothness"]) and np.isnan(m["hold_triceps_us"])
    assert m["abs_error_deg"] == pytest.approx(1.5)
    flat = table1_metrics(np.full(61, 140.2), np.zeros(61), 140.0, DT)
    assert flat["settling_s"] == 0.0 and flat["abs_error_deg"] == pytest.approx(0.2)


def test_fes_default_is_the_studys_budget_and_policy():
    c = config_for("fes").ppo
    assert (c.num_updates, c.num_envs, c.num_steps, c.batch_size) == (750, 1, 60, 60)  # 750 episodes of 60 steps
    assert c.gamma == 0.99 and c.actor_hidden == (10, 10) and c.activation == "tanh"
    assert c.distribution == "tanh_mean"
    actor, _, policy = make_ppo_networks(2, False, c.actor_hidden, distribution="tanh_mean", init_log_std=-0.5)
    linear, _, _ = make_ppo_networks(2, False, c.actor_hidden, distribution="normal", init_log_std=-0.5)
    obs = 30.0 * jax.random.normal(jax.random.PRNGKey(1), (256, 4))
    params = jax.tree.map(lambda x: 1000.0 * x, actor.init(jax.random.PRNGKey(0), jnp.zeros(4)))
    mean, log_std = actor.apply(params, obs)
    np.testing.assert_allclose(mean, jnp.tanh(linear.apply(params, obs)[0]), atol=1e-6)  # a tanh output layer
    assert float(jnp.abs(mean).max()) <= 1.0 and float(jnp.abs(linear.apply(params, obs)[0]).max()) > 1.0
    assert log_std.shape == (2,)  # a state-independent std around it (rllab's GaussianMLPPolicy)
    a = policy.sample((mean, jnp.zeros(2)), jax.random.PRNGKey(2))  # unit std around the saturated mean
    assert float(jnp.abs(a).max()) > 1.0 and float(jnp.abs(policy.postprocess(a)).max()) <= 1.0


@pytest.fixture(scope="module")
def untrained_evaluation():
    run = config_for("fes")
    env = FesReach(init_noise_deg=2.0)
    ppo = make_train(dataclasses.replace(run.ppo, init_log_std=-0.5), env)
    ts = ppo.init(jax.random.PRNGKey(0))
    return run, evaluate(run, env, make_inference_fn(ppo)(ts.params, ts.obs_stats), jax.random.PRNGKey(1))


def test_rollouts_to_table1(untrained_evaluation, tmp_path):
    run, ev = untrained_evaluation
    names = [f"{t:.0f}" for t in TEST_TARGETS_DEG]
    assert list(ev["table1"]) == names == list(ev["trajectories"]) and len(names) == 4
    for tg in names:
        tr = {k: np.asarray(v) for k, v in ev["trajectories"][tg].items()}
        assert tr["angle_deg"].shape == tr["velocity_deg_s"].shape == (10, 61)
        assert tr["pulse_width_us"].shape == (10, 60, 2) and np.all((tr["pulse_width_us"] >= 0)
                                                                     & (tr["pulse_width_us"] <= 400))
        assert np.all(np.abs(tr["angle_deg"][:, 0] - 120.0) <= 2.0 + 1e-4)  # the ±2° start jitter
        rows = [table1_metrics(a, v, float(tg), DT, pw_us=p)
                for a, v, p in zip(tr["angle_deg"], tr["velocity_deg_s"], tr["pulse_width_us"], strict=True)]
        for k in rows[0]:  # nan-aware
            np.testing.assert_equal([r[k] for r in ev["repetitions"][tg]], [r[k] for r in rows])
        for k, stat in ev["table1"][tg].items():
            v = np.asarray([r[k] for r in rows])
            v = v[np.isfinite(v)]
            assert stat["n_valid"] == v.size
            if v.size:
                assert stat["mean"] == pytest.approx(v.mean()) and stat["sd"] == pytest.approx(v.std())
    assert set(ev["table1"]["130"]) == {"abs_error_deg", "settling_s", "smoothness", "hold_biceps_us",
                                         "hold_triceps_us"}
    other = ev["second_subject"]
    assert list(other["table1"]) == names and len(other["repetitions"]["130"]) == 10
    assert other["repetitions"]["160"] != ev["repetitions"]["160"]  # another arm
    s = ev["spasm"]
    assert s["kind"] == "voluntary" and s["onset_s"] == SPASM_ONSET_S and len(s["angle_deg"]) == 75
    summary = format_summary({"env": "fes", "algo": "ppo", "env_steps": 0, "train_wall_s": 0.0,
                              "training_arm": "mjx", "evaluation": ev})
    assert "| 130 |" in summary and "voluntary spasm at 1.7 s" in summary
    from exolab.rl_plots import plot_results

    paths = plot_results({"history": [], "algo": "ppo", "env": "fes", "evaluation": ev}, tmp_path)
    assert (tmp_path / "fes_reach.png") in paths


def test_voluntary_spasm_in_the_evaluation_rollout():
    env = FesReach()
    hold = lambda obs: jnp.array([-1.0, 0.0])  # triceps at 200 µs, biceps off  # noqa: E731
    go = lambda **kw: jax.jit(lambda: rollout(env, hold, jax.random.PRNGKey(0), 140.0, 70, **kw))()  # noqa: E731
    base, sp = go(), go(spasm_onset_s=SPASM_ONSET_S)
    on = int(round(SPASM_ONSET_S / DT))  # step 34
    vol = np.asarray(sp["voluntary"])
    assert np.all(vol[:on] == 0) and np.all(vol[on + 1:on + 10, 0] > 0) and vol[:, 0].max() == pytest.approx(2.5, 1e-3)
    a0, a1 = np.asarray(base["angle_deg"]), np.asarray(sp["angle_deg"])
    np.testing.assert_array_equal(a0[:on + 1], a1[:on + 1])  # nothing happens before 1.7 s
    assert on + 2 <= np.argmax(a0 - a1 > 1.0) <= on + 6 and (a0 - a1).max() > 5.0  # flexion away from the target
    torque = go(spasm_onset_s=SPASM_ONSET_S, spasm="torque")
    assert np.all(np.asarray(torque["voluntary"]) == 0) and float((a0 - np.asarray(torque["angle_deg"])).max()) > 5.0


def test_arm_model_open_loop_error():
    model, report = fit_arm_model(jax.random.PRNGKey(0), FitConfig(duration_s=60.0, steps=200))
    from mjx_models.fes_elbow import FesElbow

    robot = FesElbow()
    pw = held_out_sequences(jax.random.PRNGKey(3), 3, steps=40)
    assert pw.shape == (3, 40, 2) and pw.min() >= 0 and pw.max() <= 400 and (pw == 0).any()
    out = open_loop_error(model, robot, pw)
    limits = robot.mj_model.jnt_range[0]
    for i in range(3):  # the model fed its own predictions, against the MJX arm from the same start
        true = np.asarray(acquire(robot, jnp.asarray(pw[i])))
        kin, h, pred = jnp.asarray(true[0]), jnp.zeros(2), [true[0, 0]]
        for p in jnp.asarray(pw[i]):
            nxt = model.step(kin, p, h)
            phi = float(np.clip(nxt[0], *limits))
            kin = nxt if phi == float(nxt[0]) else jnp.asarray([phi, 0.0, 0.0])
            h = next_history(h, p, robot.dt)
            pred.append(float(kin[0]))
        e = np.degrees(np.abs(np.asarray(pred) - true[:, 0]))
        assert out["rmse_deg"][i] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-3, abs=1e-3)
        assert out["final_deg"][i] == pytest.approx(e[-1], rel=1e-3, abs=1e-3)
    assert out["rmse_deg_mean"] == pytest.approx(np.mean(out["rmse_deg"]))
    assert out["rmse_deg_mean"] > report["val_rmse_deg"]  # compounding: worse than one step ahead

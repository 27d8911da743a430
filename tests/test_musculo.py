"""The reduced MyoSuite/MoBL arm (mjx_models.myoarm) and the excitations computed for it (tasks.musculo): the
model loads and steps, static optimisation reproduces a required torque, the computed excitations drive a
short elbow flexion within a stated tolerance (open loop and with feedback), and the electrodes' excitation
changes before the muscles' force and before the motion."""

from __future__ import annotations

import os
import pathlib
import warnings

import jax
import numpy as np
import pytest

pytest.importorskip("myo_sim", reason="myo-sim (MyoSuite's models) is not installed: pip install myo-sim==0.2.3")

from mjx_models import myoarm  # noqa: E402
from tasks import musculo, myo  # noqa: E402


@pytest.fixture(scope="module")
def arm() -> myoarm.MyoArm:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return myoarm.MyoArm()


@pytest.fixture(scope="module")
def flexion(arm):
    """Elbow 15° → 75° → 15° (minimum jerk, 0.8 s each way) with the shoulder at 10° flexion, 10° abduction."""
    dt = arm.mj_model.opt.timestep
    q = musculo.reach(dt, (10, 10, 15), (0, 0, 60), rest_s=0.3, move_s=0.8, hold_s=0.3)
    return {mode: musculo.simulate(arm, q, mode=mode) for mode in ("feedback", "open_loop")}


def test_the_model_loads_and_steps(arm):
    import mujoco

    m = arm.mj_model
    assert m.nq == m.nv == 14 and arm.G.shape == (14, 3)
    assert m.nu == len(myoarm.SHOULDER_MUSCLES) + len(myoarm.ELBOW_MUSCLES) + 1
    assert arm.channel_names == myo.MUSCLES  # the study's 9 electrodes, in the existing generator's order
    d = arm.make_data(np.deg2rad([90.0, 45.0, 30.0]))
    rng = np.random.default_rng(0)
    for _ in range(100):
        d.ctrl[:] = rng.uniform(0, 1, m.nu)
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.act))
    # the girdle follows the elevation angle: qpos stays on qpos = G q (soft equality constraints)
    q = d.qpos[arm.independent_dofs]
    assert np.abs(d.qpos - arm.G @ q).max() < 1e-2


def test_exo3_coordinates_round_trip():
    q = np.deg2rad([[30.0, 20.0, 40.0], [90.0, 0.0, 10.0], [0.0, 90.0, 0.0], [-20.0, 10.0, 5.0], [60, 60, 100]])
    np.testing.assert_allclose(myoarm.model_to_exo3(myoarm.exo3_to_model(q)), q, atol=1e-9)


def test_static_optimisation_reproduces_the_required_torque(arm):
    import mujoco

    d = mujoco.MjData(arm.mj_model)
    q, qd, qdd = np.deg2rad([80.0, 60.0, 70.0]), np.array([0.3, 0.5, -1.0]), np.array([2.0, 5.0, -8.0])
    tau = musculo.inverse_dynamics(arm, d, q, qd, qdd)
    assert np.abs(tau[1]) > 1.0  # holding the arm at 60° elevation takes real torque
    A, c = musculo._muscle_terms(arm, d)
    a, residual = musculo.static_optimisation(A, tau - c)
    assert a.min() >= 0.0 and a.max() <= 1.0
    np.testing.assert_allclose(A @ a + c, tau, atol=5e-3)
    assert np.abs(residual).max() < 5e-3
    # minimum Σa²: no other feasible activation found by a random search has a lower cost
    rng = np.random.default_rng(1)
    null = np.linalg.svd(A)[2][3:]  # directions that leave the torque unchanged
    for _ in range(200):
        b = a + null.T @ rng.normal(0.0, 0.02, len(null))
        if b.min() >= 0 and b.max() <= 1:
            assert b @ b >= a @ a - 1e-9


def test_the_excitations_track_an_elbow_flexion(arm, flexion):
    fb, ol = flexion["feedback"], flexion["open_loop"]
    # with feedback (computed muscle control): within 0.5° RMS and 1° at worst on every joint
    assert fb.tracking_rmse_deg.max() < 0.5 and fb.tracking_max_deg.max() < 1.0, fb.tracking_max_deg
    # open loop, from the reference trajectory alone: the arm drifts, but stays within 2° RMS, 4° at worst
    assert ol.tracking_rmse_deg.max() < 2.0 and ol.tracking_max_deg.max() < 4.0, ol.tracking_max_deg
    assert np.abs(fb.residual).max() < 1e-2  # the muscles supply the whole torque (no reserve needed)
    # the excitations are the whole story: replayed open loop they give the same movement (to rounding: the
    # constraint solver's warm start differs by an extra mj_forward per step in `simulate`)
    np.testing.assert_allclose(musculo.replay(arm, fb), fb.q_sim, atol=1e-9)
    assert np.all((fb.u >= 0) & (fb.u <= 1)) and np.all(np.isfinite(fb.excitation))


def test_excitation_onset_precedes_force_and_motion(arm, flexion):
    p = musculo.default_params()
    on = musculo.onsets(flexion["feedback"], arm)
    assert on["input"] - on["emg"] == pytest.approx(p.emd_s, abs=1e-9)  # the electrodes lead by the EMD
    emd = on["force"] - on["emg"]  # electromechanical delay: EMG onset to force onset
    assert 0.03 <= emd <= 0.10, on  # Cavanagh & Komi 1979: ≈40–55 ms for the elbow flexors
    assert 0.03 <= on["motion"] - on["emg"] <= 0.15, on


def test_raw_emg_from_the_excitations(arm, flexion):
    cfg = myo.small_config()
    user = myo.sample_users(jax.random.PRNGKey(0), 2)[0]
    traits = myo.user_traits(user, cfg)
    res = flexion["feedback"]
    x = musculo.emg(np.random.default_rng(0), res, arm, traits, session=1, cfg=cfg, fatigue=0.2)
    assert x.shape == (int((len(res.u) - 1) * res.dt * 1925.125), 9) and x.dtype == np.float32
    assert np.all(np.isfinite(x))
    # the active channels carry more power than the silent ones (before crosstalk and noise)
    active = arm.channels(res.excitation).max(0) > 0.03
    power = (x**2).mean(0)
    assert power[active].mean() > power[~active].mean()


def test_batched_static_optimisation_is_the_per_step_one(arm):
    """`static_optimisation_batch` (dual semismooth Newton, vectorised) solves the same problem as the BVLS
    solver, step by step, on a 3-joint movement — and honours a lower bound (co-contraction)."""
    import mujoco

    dt = arm.mj_model.opt.timestep
    q = myoarm.exo3_to_model(musculo.repetition(np.random.default_rng(3), dt, 4.0))
    qd, qdd = musculo.derivatives(q, dt)
    d = mujoco.MjData(arm.mj_model)
    A, b = [], []
    for t in range(0, len(q), 37):
        tau = musculo.inverse_dynamics(arm, d, q[t], qd[t], qdd[t])
        At, c = musculo._muscle_terms(arm, d)
        A.append(At)
        b.append(tau - c)
    A, b = np.array(A), np.array(b)
    a, r = musculo.static_optimisation_batch(A, b)
    for t in range(len(A)):
        a1, r1 = musculo.static_optimisation(A[t], b[t])
        np.testing.assert_allclose(a[t], a1, atol=1e-6)
        np.testing.assert_allclose(r[t], r1, atol=1e-6)
    a_lo, r_lo = musculo.static_optimisation_batch(A, b, lo=0.05)
    assert a_lo.min() >= 0.05 - 1e-12 and a_lo.max() <= 1.0
    assert np.abs(r_lo).max() < 1e-2 and (a_lo**2).sum() > (a**2).sum()  # the floor costs, the torque still met


def _user(k: int):
    cfg = myo.default_config()
    users = myo.sample_users(jax.random.PRNGKey(0), 8)
    traits = [myo.user_traits(u, cfg) for u in users]
    return users[k], traits[k], musculo.user_muscles(users[k], traits[k])


def test_users_differ_and_the_load_is_carried(arm):
    import mujoco

    ums = [_user(k)[2] for k in range(8)]
    for field in ("mass_scale", "strength", "tau_act_s", "tau_deact_s", "delay_s", "floor"):
        values = [getattr(u, field) for u in ums]
        assert np.std(values) > 0.05 * np.mean(values), field  # users differ in every parameter
    um = ums[0]
    m0, m1 = musculo.user_model(arm, um, 0.0), musculo.user_model(arm, um, 1.0)
    assert m1.body_mass.sum() == pytest.approx(m0.body_mass.sum() + 1.0)
    assert arm.mj_model.body_mass.sum() != pytest.approx(m0.body_mass.sum())  # the shared arm is untouched
    # holding the forearm horizontal takes more elbow torque with 1 kg in the hand: about g × 1 kg × forearm length
    q = np.deg2rad([90.0, 10.0, 90.0])
    t0 = musculo.inverse_dynamics(arm, mujoco.MjData(m0), q, np.zeros(3), np.zeros(3), m=m0)
    t1 = musculo.inverse_dynamics(arm, mujoco.MjData(m1), q, np.zeros(3), np.zeros(3), m=m1)
    assert 2.0 < abs(t1[2] - t0[2]) < 4.0, (t0, t1)


def test_emg_leads_motion_by_each_users_delay(arm):
    """For an elbow flexion from rest, the electrodes' excitation changes at least the user's pure delay before
    the joint moves, and not much more (activation dynamics and static optimisation add ≤ 60 ms)."""
    dt = arm.mj_model.opt.timestep
    q = musculo.reach(dt, (10, 10, 15), (0, 0, 60), rest_s=0.4, move_s=0.8, hold_s=0.3)
    leads = []
    for k in (0, 5):
        _, _, um = _user(k)
        u, residual = musculo.excitations(arm, musculo.user_model(arm, um), q, dt, um, assistance=0.5)
        assert np.abs(residual).max() < 1e-2 and u.min() >= um.floor - 1e-12 and u.max() <= 1.0
        exc = arm.channels(musculo.lead(u, um.delay_s, dt))
        lead = musculo.onset(np.gradient(q[:, 2], dt), dt) - musculo.onset(exc, dt)
        assert um.delay_s - dt <= lead <= um.delay_s + 0.06, (k, lead, um.delay_s)
        leads.append(lead)
    assert leads[0] != pytest.approx(leads[1], abs=0.01)  # two users, two delays


def test_population_emg_is_deterministic_and_matches_a_serial_run(arm):
    cfg = myo.default_config()
    users = myo.sample_users(jax.random.PRNGKey(0), 8)[:2]
    traits = [myo.user_traits(u, cfg) for u in users]
    dt = arm.mj_model.opt.timestep
    q = musculo.reach(dt, (10, 10, 15), (0, 20, 50), rest_s=0.2, move_s=0.6, hold_s=0.2)
    jobs = [{"user": u, "q": q, "load_kg": load, "n_emg": int((len(q) - 1) * dt * 1925.125), "session": 1,
             "fatigue": 0.3, "seed": 11 + u} for u in (0, 1) for load in (0.0, 1.0)]
    a = list(musculo.population_emg(users, traits, jobs, dt, cfg, workers=2))
    b = list(musculo.population_emg(users, traits, jobs, dt, cfg, workers=1))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
        assert x.dtype == np.float32 and np.all(np.isfinite(x))
    assert not np.array_equal(a[0], a[2])  # another user, another EMG


def test_population_emg_workers_run_from_a_script_without_a_main_guard(tmp_path):
    """The worker processes are spawned (the parent runs JAX's threads), yet a user's plain script needs no
    `if __name__ == "__main__"` guard: it is not re-run in the workers."""
    import subprocess
    import sys

    script = tmp_path / "plain.py"
    script.write_text(
        "import jax, numpy as np\n"
        "from tasks import musculo, myo\n"
        "print('top level ran')\n"
        "cfg = myo.default_config()\n"
        "users = myo.sample_users(jax.random.PRNGKey(0), 2)\n"
        "traits = [myo.user_traits(u, cfg) for u in users]\n"
        "q = musculo.reach(0.002, (10, 10, 15), (0, 20, 40), rest_s=0.1, move_s=0.3, hold_s=0.1)\n"
        "jobs = [dict(user=u, q=q, load_kg=0.0, n_emg=900, session=0, fatigue=0.1, seed=u) for u in (0, 1)]\n"
        "out = list(musculo.population_emg(users, traits, jobs, 0.002, cfg, workers=2))\n"
        "print('shapes', [o.shape for o in out])\n")
    root = pathlib.Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.count("top level ran") == 1 and "shapes [(900, 9), (900, 9)]" in r.stdout


def test_make_dataset_on_the_musculoskeletal_population_end_to_end():
    """The dataset's musculo branch (the default population) at a tiny scale: 2 users × 14 movements × 1 repetition
    through exo3, the users' arms, the electrodes and the causal pipeline; the kinematics are the torque
    population's, the EMG is not; the main job's config resolves to it."""
    import dataclasses

    assert myo.default_config().emg_source == "musculo" and myo.small_config().emg_source == "torque"
    cfg = dataclasses.replace(myo.small_config(), n_users=2, n_reps=1, emg_source="musculo")
    ds = myo.make_dataset(cfg, jax.random.PRNGKey(0), keep_raw=True)
    torque = myo.make_dataset(dataclasses.replace(cfg, emg_source="torque"), jax.random.PRNGKey(0), keep_raw=True)
    assert ds.tasks.signals.shape == torque.tasks.signals.shape and ds.tasks.signals.shape[-1] == 21
    x, y = np.asarray(ds.tasks.signals), np.asarray(torque.tasks.signals)
    assert np.all(np.isfinite(x))
    np.testing.assert_array_equal(x[..., 9:], y[..., 9:])  # gyroscopes and encoders: the same movement
    emg = np.concatenate([r["emg"] for task in ds.raw for r in task])
    assert emg.std(0).min() > 1e-3 and not np.allclose(x[..., :9], y[..., :9], atol=1e-3)


def test_static_optimisation_counts_thelens_passive_force(arm):
    """The default passive curve is Thelen 2003's (zero up to the optimal fibre length, F0 at 60 % strain); at the
    hanging arm it leaves the muscles far less passive torque to hold than MuJoCo's curve with myo-sim's
    parameters (which made flexions start with the extensors letting go, docs/s1_musculoskeletal.md)."""
    import mujoco

    np.testing.assert_allclose(musculo.thelen_passive(np.array([0.8, 1.0, 1.3, 1.6])),
                               [0.0, 0.0, (np.exp(2.0) - 1) / (np.exp(4.0) - 1), 1.0])
    assert myo.MyoConfig().passive_curve == "thelen"
    with pytest.raises(ValueError, match="passive_curve"):
        myo.MyoConfig(passive_curve="hill")
    m = musculo.user_model(arm, _user(0)[2])
    d = mujoco.MjData(m)
    q, z = np.deg2rad([90.0, 0.0, 10.0]), np.zeros(3)
    # at rest with the exoskeleton carrying all of gravity, b is minus the muscles' passive torque
    passive = {c: -musculo._so_terms(arm, m, d, q, z, z, 1.0, c)[1] for c in ("thelen", "mujoco")}
    assert 0 < passive["thelen"][2] < 0.6 * passive["mujoco"][2]  # elbow flexion
    assert 0 < passive["thelen"][1] < 0.6 * passive["mujoco"][1]  # shoulder elevation
    with pytest.raises(ValueError, match="passive"):
        musculo._so_terms(arm, m, d, q, z, z, 1.0, "hill")

"""The simulated 112-task myoelectric dataset (small config): structure, physiology, splits, determinism."""

import jax
import myo_gap
import numpy as np
import pytest

from tasks import myo, myo_cache
from tasks import signals as S


@pytest.fixture(scope="module")
def ds():
    return myo.make_dataset(myo.small_config(), jax.random.PRNGKey(0), keep_raw=True)


def test_structure_is_8_users_by_14_movements_by_5_shots(ds):
    ts = ds.tasks
    assert ts.n_tasks == 112 and ts.n_shots == 5 and ts.signals.shape[-1] == 21 and ts.targets.shape[-1] == 3
    assert ts.window == 481 and ts.horizon // ts.target_stride == 5
    assert len(set(ts.task_names)) == 112 and ds.loaded.sum() == 56
    assert np.all(np.isfinite(np.asarray(ts.signals)))
    h = [u["height_cm"] for u in ds.users]
    m = [u["mass_kg"] for u in ds.users]
    assert 150 < min(h) < 160 and 182 < max(h) < 190 and 48 <= min(m) and max(m) <= 92
    assert sum(u["female"] for u in ds.users) == 2 and all(24 <= u["age"] <= 30 for u in ds.users)


def test_native_rates_and_gyro_range(ds):
    r = ds.raw[0][0]
    dur = len(r["encoders"]) / S.ENCODER_HZ
    assert len(r["emg"]) == pytest.approx(dur * S.EMG_HZ, abs=2)
    assert len(r["gyro"]) == pytest.approx(dur * S.IMU_HZ, abs=2)
    assert r["emg"].shape[1] == 9 and r["gyro"].shape[1] == 9 and r["encoders"].shape[1] == 3
    assert np.abs(np.concatenate([ds.raw[t][0]["gyro"] for t in range(0, 112, 7)])).max() <= 250.0


def test_only_the_moving_joints_move(ds):
    elbow_only = 0  # user 0, movement 0 = elbow flexion
    q = np.rad2deg(ds.raw[elbow_only][0]["encoders"])
    span = q.max(0) - q.min(0)
    assert span[2] > 50 and span[0] < 10 and span[1] < 10


def test_emg_onset_precedes_motion_by_each_users_electromechanical_delay(ds):
    """Onsets measured offline as an analyst would (a zero-phase envelope: this is a property of the data, not
    of the causal pipeline the decoders see), after the first 0.15 s in which the arm settles in the exoskeleton.
    Motion onset is a 2° excursion, which comes after the movement starts: the EMG leads it by more than the
    electromechanical delay, by at least that delay for every user."""
    for user in range(8):
        r = ds.raw[user * 14][0]  # elbow flexion, unloaded
        move_on = S.motion_onset(r["encoders"][:, 2])
        emg_on = S.emg_onset(r["emg"][:, 0], move_on)  # biceps
        emd = myo.user_traits(ds.users[user], myo.small_config())["emd"]
        assert emd - 0.01 < move_on - emg_on < emd + 0.15, (user, move_on - emg_on, emd)


def test_fatigue_grows_within_each_session_and_sessions_cover_all_movements(ds):
    for user in range(8):
        fat = np.array([[ds.raw[user * 14 + mv][r]["fatigue"] for r in range(5)] for mv in range(14)])
        ses = np.array([ds.raw[user * 14 + mv][0]["session"] for mv in range(14)])
        assert set(ses) == {0, 1, 2, 3}
        for s in range(4):
            f = np.sort(fat[ses == s].ravel())
            assert f[-1] == pytest.approx(1.0) and f[0] < 0.3


def test_scenario_splits_are_disjoint_where_they_must_be(ds):
    s = myo.scenario_split(ds, "new_repetitions")
    assert len(s["train_shots"]) == 4 and not set(s["train_shots"]) & set(s["test_shots"])
    s = myo.scenario_split(ds, "new_movements")
    assert not ds.loaded[s["train_tasks"]].any() and ds.loaded[s["test_tasks"]].all()
    s = myo.scenario_split(ds, "new_movements", movement_split="random")
    assert len(np.unique(ds.movement[s["train_tasks"]])) == 11
    s = myo.scenario_split(ds, "new_users")
    assert len(np.unique(ds.user[s["train_tasks"]])) == 6 and not set(ds.user[s["train_tasks"]]) & set(
        ds.user[s["test_tasks"]])
    s = myo.scenario_split(ds, "new_users_new_movements")
    assert not ds.loaded[s["train_tasks"]].any() and ds.loaded[s["test_tasks"]].all()
    assert len(s["train_tasks"]) == 42 and len(s["test_tasks"]) == 14
    with pytest.raises(ValueError, match="choose one of"):
        myo.scenario_split(ds, "new_planets")


def test_deterministic_from_the_key(ds):
    """The same key gives the same signals; another key gives other users (sampled as make_dataset does).
    `b` comes through the run's dataset cache: either another process simulated it (another worker, a notebook)
    or this one simulates it again now with the fixture's compiled rollouts; either way it must equal the
    fixture's own simulation, so the cache serves the data a simulation gives."""
    b = myo_cache.dataset(myo.small_config(), jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(ds.tasks.signals), np.asarray(b.tasks.signals))
    np.testing.assert_array_equal(np.asarray(ds.tasks.targets), np.asarray(b.tasks.targets))
    np.testing.assert_array_equal(np.asarray(ds.tasks.lengths), np.asarray(b.tasks.lengths))
    assert ds.tasks.task_names == b.tasks.task_names and np.array_equal(ds.loaded, b.loaded)
    assert ds.users == b.users == myo.sample_users(jax.random.PRNGKey(0), 8) != myo.sample_users(
        jax.random.PRNGKey(6), 8)


def test_personalisation_matters_a_decoder_of_six_users_does_worse_on_new_users(ds, optimised_compile):
    reps, users = myo_gap.personalisation_gap(ds, seed=0, steps=800, compiler_options=optimised_compile)
    print(f"attention CNN-LSTM on six users: unseen repetitions {reps:.4f}, unseen users {users:.4f}")
    assert users > 1.5 * reps


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured (benchmarks/dropped_channels.py): CNN-Bi-LSTM degrades less than "
                   "attention when EMG channels are dropped; the study's claim holds only against Bi-LSTM and IBPA")
def test_attention_tolerates_dropped_channels_better_than_every_baseline(ds):
    from learners.networks.decoders import DECODERS
    from tasks.taskset import normalise, stats

    tasks = np.arange(ds.tasks.n_tasks)
    ts = normalise(ds.tasks, *stats(ds.tasks, tasks, np.arange(4)))
    key = jax.random.PRNGKey(7)
    ratio = {}
    for name in DECODERS:
        dec, params = myo_gap.train_decoder(ts, name, tasks, np.arange(4), 800, 0)
        intact = myo_gap.evaluate(ts, dec, params, tasks, [4], key)
        masks = [np.where(np.arange(21) == c, 0.0, 1.0) for c in range(9)]
        ratio[name] = np.mean([myo_gap.evaluate(ts, dec, params, tasks, [4], key, m) for m in masks]) / intact
    assert all(ratio["attention_cnn_lstm"] < ratio[n] for n in DECODERS if n != "attention_cnn_lstm"), ratio

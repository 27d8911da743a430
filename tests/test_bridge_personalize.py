"""The online personalisation experiment: the simulated wearer's online EMG and features against the offline
pipeline, the session's plan and support set, and the whole experiment through the bridge on a simulated rig."""

import json
import time
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from bridge import boards, log
from exolab import bridge_personalize as BP
from tasks import myo, myo_cache, myo_online
from tasks import signals as S
from tasks.taskset import stats


@pytest.fixture(scope="module")
def user():
    cfg = myo.small_config()
    u = myo.sample_users(jax.random.PRNGKey(0), cfg.n_users)[1]
    return u, myo.user_traits(u, cfg), cfg


def test_streamed_emg_has_the_offline_generators_amplitude_in_any_chunking(user):
    u, traits, cfg = user
    tau = np.tile([[8.0, 3.0, 4.0]], (int(4 * S.EMG_HZ), 1))  # constant human torque, 4 s
    offline = myo._emg(np.random.default_rng(1), tau, S.EMG_HZ, len(tau), traits, 0.5, 0, cfg)
    synth = myo_online.EmgSynth(traits, cfg, seed=3, session=0, fatigue=0.5)
    sizes = np.random.default_rng(0).integers(1, 9, size=len(tau))
    edges = np.minimum(np.cumsum(sizes), len(tau))
    chunks, start = [], 0
    for end in edges[edges > 0]:
        if end > start:
            chunks.append(synth(tau[start:end]))
            start = end
    online = np.concatenate(chunks)
    assert online.shape == offline.shape == (len(tau), 9) and online.dtype == np.float32
    rms = lambda x: np.sqrt(np.mean(x[int(S.EMG_HZ):] ** 2, axis=0))  # noqa: E731  (after the filters settle)
    np.testing.assert_allclose(rms(online), rms(offline), rtol=0.1)
    spec = lambda x: np.abs(np.fft.rfft(x[int(S.EMG_HZ):, 0])) ** 2  # noqa: E731
    f = np.fft.rfftfreq(len(tau) - int(S.EMG_HZ), 1 / S.EMG_HZ)
    centroid = lambda p: np.sum(f * p) / np.sum(p)  # noqa: E731
    assert abs(centroid(spec(online)) - centroid(spec(offline))) < 15.0  # Hz: the same carrier bands
    with pytest.raises(ValueError, match="session must be in"):
        myo_online.EmgSynth(traits, cfg, seed=0, session=cfg.n_sessions)


def test_online_features_of_the_simulated_wearer_equal_the_offline_pipeline_over_the_whole_window(user):
    """The streams start at different instants, as on a rig: EMG before the IMU and encoders have delivered is
    dropped, and from then on every window equals the offline pipeline's on the streams as received."""
    u, traits, cfg = user
    n = int(3 * S.EMG_HZ)
    t = np.arange(n) / S.EMG_HZ
    tau = np.stack([10 * np.sin(2 * np.pi * 0.5 * t) + 10, 2 + 0 * t, 5 * (1 + np.cos(2 * np.pi * 0.7 * t))], 1)
    emg = myo_online.EmgSynth(traits, cfg, seed=0)(tau)
    ti, te = np.arange(int(3 * S.IMU_HZ)) / S.IMU_HZ, np.arange(int(3 * S.ENCODER_HZ)) / S.ENCODER_HZ
    gyro = np.stack([40 * np.sin(2 * np.pi * 0.5 * ti + k) for k in range(12)], 1)  # a wider IMU frame
    enc = np.stack([0.5 + 0.3 * np.sin(2 * np.pi * 0.4 * te + k) for k in range(3)], 1)
    cols = [0, 2, 4, 5, 6, 7, 8, 9, 11]
    fused, _ = myo.process_repetition(emg, gyro[:, cols], enc, cfg)
    online = myo_online.OnlineFeatures(cfg, gyro_columns=cols)
    assert online.push(emg[:30], gyro[:0], np.rad2deg(enc[:8])) is None  # no IMU sample yet: dropped
    held = lambda i, fs: int(np.floor(i * fs / S.EMG_HZ + 1e-9))  # noqa: E731
    emg, gyro, enc = emg[30:], gyro[2:], enc[8:]  # from the next chunk on, all three streams deliver
    fused_late, _ = myo.process_repetition(emg, gyro[:, cols], enc, cfg)
    windows = 0
    for i1 in range(30, len(emg) + 1, 30):
        i0 = i1 - 30
        a, b = (held(i0 - 1, S.IMU_HZ) + 1 if i0 else 0), held(i1 - 1, S.IMU_HZ) + 1
        c, d = (held(i0 - 1, S.ENCODER_HZ) + 1 if i0 else 0), held(i1 - 1, S.ENCODER_HZ) + 1
        w = online.push(emg[i0:i1], gyro[a:b], np.rad2deg(enc[c:d]))
        if w is not None:
            np.testing.assert_allclose(w, fused_late[i1 - 481 : i1], rtol=1e-4, atol=1e-5)
            windows += 1
    assert windows > 100 and fused.shape == (n, 21)


def test_plan_starts_and_ends_at_rest_holds_the_goal_and_its_velocity_is_its_derivative():
    job = BP.OnlineJob(reps_task1=2, reps_task2=1, move_s=0.5, rest_s=0.3, hold_s=0.4, settle_s=1.0)
    reps, adapt_at, end = BP.timeline(job)
    assert [(r.phase, r.task) for r in reps] == [("before", "track")] * 2 + [("before", "lift")] + \
        [("after", "track")] * 2 + [("after", "lift")]
    assert reps[3].t0 == pytest.approx(adapt_at + job.adapt_rest_s) and end > reps[-1].t1
    start = (0.0, 0.0, 10.0)
    plan = BP.Plan(tuple(reps), start, job.move_s, job.rest_s, job.hold_s)
    t = np.linspace(0, end, 5000)
    q, qd = plan(t)
    np.testing.assert_allclose(np.rad2deg(plan(np.array([0.0, reps[0].t0 + 0.1, reps[2].t1 - 0.01]))[0]),
                               [start] * 3, atol=1e-6)
    hold = reps[2].t0 + job.rest_s + job.move_s + job.hold_s / 2
    np.testing.assert_allclose(np.rad2deg(plan(np.array([hold]))[0][0]), BP.TASK_GOALS_DEG["lift"], atol=1e-6)
    np.testing.assert_allclose(np.gradient(q, t, axis=0), qd, atol=0.05 * np.abs(qd).max())


def test_support_set_pairs_each_window_with_the_angles_read_after_it():
    ticks = [{"t": 10.0 + 0.01 * i, "q": [0.0, 2.0 * i, 30.0]} for i in range(200)]  # deg; joint 1 ramps 200°/s
    windows = [(10.0 + 0.016 * j, np.full((481, 21), j, np.float32)) for j in range(120)]
    x, y = BP.support_set(windows, ticks, 32, horizon=100, stride=20)
    assert x.shape == (32, 481, 21) and y.shape == (32, 5, 3)
    j = x[:, 0, 0].astype(int)
    assert j[0] == 0 and np.all(np.diff(j) > 0)  # spread over the repetition, in order
    t_win = 10.0 + 0.016 * j
    # the angles stride, 2·stride, …, horizon samples after the window, as offline (tasks.signals.gather_windows)
    expect = np.deg2rad(200.0 * (t_win[:, None] - 10.0 + np.arange(20, 101, 20)[None] / S.EMG_HZ))
    np.testing.assert_allclose(y[..., 1], expect, atol=1e-5)
    np.testing.assert_allclose(y[..., 2], np.deg2rad(30.0), atol=1e-6)
    with pytest.raises(ValueError, match="fewer than support_windows=500"):
        BP.support_set(windows, ticks, 500, 100, 20)


def test_online_predictors_are_scored_on_the_same_ticks():
    """`prediction_errors`: on a parabola every predictor's error is known — constant acceleration is exact,
    constant velocity misses by the curvature, holding by the whole change; a decoder that outputs the future
    angle scores 0; the last lead_s of the record (no future there) is NaN for all."""
    rate, lead = 100.0, 0.08
    t = np.arange(300) / rate
    q = np.stack([50.0 * t**2, 20.0 * t, np.full_like(t, 30.0)], 1)  # deg
    future = np.stack([50.0 * (t + lead) ** 2, 20.0 * (t + lead), np.full_like(t, 30.0)], 1)
    errs, fits = BP.prediction_errors(t, q, future, lead, rate, np.arange(300) < 150)
    ok = t + lead <= t[-1]
    assert all(np.isnan(e[~ok]).all() for e in errs.values())
    np.testing.assert_allclose(errs["decoder"][ok], 0.0, atol=1e-6)
    np.testing.assert_allclose(errs["acceleration"][ok & (t > 0.2)], 0.0, atol=1e-4)
    hold = errs["hold"][ok & (t > 0.2)]
    np.testing.assert_allclose(hold[:, 1], (20.0 * lead) ** 2, rtol=1e-4)
    vel = errs["velocity"][ok & (t > 0.2)][:, 0]
    assert 0 < vel.min() and vel.max() < hold[:, 0].min()  # a line misses the curvature, less than holding
    assert fits["velocity"] == min(BP.FIT_TICKS)  # the shortest line is the least wrong on a parabola


class _FailingLoop:
    """A loop whose tick `n` raises `error` without stopping itself, as a fault outside `ControlLoop.step` would
    (in the session's own code between ticks, Ctrl-C in its sleep)."""

    def __init__(self, n, error):
        self.n, self.error, self.ticks, self.stopped = n, error, 0, []

    def step(self):
        self.ticks += 1
        if self.ticks == self.n:
            raise self.error
        return {}

    def stop_on(self, error):
        self.stopped.append(error)
        return f"stopped: {type(error).__name__}: {error}"


@pytest.mark.parametrize("error", [RuntimeError("XLA: RESOURCE_EXHAUSTED"), KeyboardInterrupt(),
                                   boards.LinkLost("unplugged")])
def test_any_fault_in_the_session_loop_makes_the_loop_stop_safely(error):
    """Issue 39: the session caught only LinkLost / StreamLost, so another fault skipped the safe stop."""
    loop = _FailingLoop(5, error)
    job = SimpleNamespace(rate_hz=100.0, oracle=False, rest_s=1.0)
    later = SimpleNamespace(t0=100.0, t1=200.0, phase="pre", task="track", index=0)  # never reached
    args = (job, loop, SimpleNamespace(record=None), None, None, [later], 1e9, 2.0, time.monotonic(), {})
    if isinstance(error, boards.LinkLost):  # a lost device: the session ends with the reason
        assert BP._session(*args)[2].startswith("stopped: LinkLost")
    else:  # anything else is re-raised after the safe stop
        with pytest.raises(type(error)):
            BP._session(*args)
    assert loop.stopped == [error] and loop.ticks == 5


def _untrained_meta_model(user):
    """The meta-model's interface with an untrained decoder: the plumbing test needs no meta-training."""
    from learners.maml import MAMLConfig, decoder_predict, make_maml
    from learners.networks.decoders import make_decoder

    u, traits, cfg = user
    dec = make_decoder("attention_cnn_lstm", 5, 3)
    params = dec.init(jax.random.PRNGKey(0), np.zeros((481, 21), np.float32))
    sig = (np.r_[np.full(9, 0.05), np.zeros(9), np.full(3, 0.5)].astype(np.float32),
           np.r_[np.full(9, 0.05), np.full(9, 50.0), np.full(3, 0.5)].astype(np.float32))
    tgt = (np.full(3, 0.5, np.float32), np.full(3, 0.3, np.float32))
    return {"dec": dec, "params": params, "norm": (sig, tgt), "maml": make_maml(MAMLConfig(), decoder_predict(dec)),
            "myo_cfg": cfg, "user_id": 1, "user": u, "traits": traits, "window": 481, "horizon": 100,
            "target_stride": 20}


def test_online_personalisation_runs_through_the_bridge_and_swaps_parameters_without_stopping(tmp_path, user):
    job = BP.OnlineJob(reps_task1=1, reps_task2=1, move_s=0.6, rest_s=0.35, hold_s=0.4, settle_s=1.0,
                       adapt_rest_s=1.5, support_windows=16, max_unacked=100)
    # max_unacked=100: the simulated rig shares 2 loaded cores with the other test workers and this is not a
    # timing test (a board silent for 10 periods stopping the loop is tests/test_bridge_faults.py's)
    lines = []
    out = tmp_path / "online"
    s = BP.run(job, out, mm=_untrained_meta_model(user), log_fn=lines.append)
    for name in ("summary.json", "summary.md", "repetitions.csv", "loop.jsonl", "session.png", "figure6.png"):
        assert (out / name).exists(), name
    assert s["stopped"] == "done" and json.loads((out / "summary.json").read_text())["ticks"] == s["ticks"]
    a = s["adaptation"]
    assert a["support_windows"] == 16 and a["swapped_before_after_phase"] and s["decoder_versions"] == [0, 1]
    records = [r for r in log.read(out / "loop.jsonl") if "cmd" in r]
    assert len(records) == s["ticks"]
    # the loop never stopped for the swap: no long gap in its ticks around it, and version 1 only after it
    t = np.array([r["t"] for r in records])
    v = np.array([r["decoder"] for r in records])
    first_new = np.argmax(v == 1)
    assert v[first_new:].min() == 1 and v[:first_new].max() == 0
    # a loop that waited for the adaptation (or its compilation, seconds) would show a gap that long; the
    # bound is loose because real time on a loaded 2-core CI host is approximate (how many of the 100 Hz
    # ticks a loaded host keeps is measured by the summary's tick_period_ms, not asserted here)
    assert np.diff(t[max(0, first_new - 50): first_new + 50]).max() < 0.5
    if a["seconds"] > 0.5:
        assert a["loop_max_tick_ms"] is not None and a["loop_max_tick_ms"] < 500.0, a
    assert all(np.all(np.abs(r["cmd"]) <= 40.0) for r in records)
    rows = s["repetitions"]
    assert [(r["phase"], r["task"]) for r in rows] == [("before", "track"), ("before", "lift"),
                                                       ("after", "track"), ("after", "lift")]
    for r in rows:
        assert r["rms_emg_mv"] > 0.01 and r["rms_human_torque_nm"] > 0.5, r  # the wearer worked, EMG flowed
        assert np.isfinite([r[k] for k, _ in BP.METRICS]).all(), r
    assert "task 1 (track) before" in (out / "summary.md").read_text()


def test_a_session_the_loop_stopped_partway_still_writes_its_summary(tmp_path, user, monkeypatch):
    """A loop stopped by a fault (here: an AckLost after its first 3.2 s, injected by cutting the session's ticks
    there) left the later repetitions without ticks; the evaluation then failed on an empty array and wrote
    nothing. Now the unfinished repetitions are marked, the table holds those that ran, and it says why."""
    session = BP._session

    def stopped_early(*args, **kw):
        ticks, adapt_info, _ = session(*args, **kw)
        t0 = ticks[0]["t"]
        cut = [r for r in ticks if r["t"] - t0 < 3.2]  # the first repetition ends at 2.5 s
        return cut, {}, "stopped: AckLost: 11 commands unacknowledged (injected)"

    monkeypatch.setattr(BP, "_session", stopped_early)
    job = BP.OnlineJob(reps_task1=1, reps_task2=1, move_s=0.6, rest_s=0.35, hold_s=0.4, settle_s=0.2,
                       adapt_rest_s=1.0, support_windows=16, max_unacked=100)
    out = tmp_path / "stopped"
    s = BP.run(job, out, mm=_untrained_meta_model(user), log_fn=lambda *a: None)
    assert s["stopped"].startswith("stopped: AckLost")
    ran = [r["ran"] for r in s["repetitions"]]
    assert ran[0] and not any(ran[1:]), ran  # only the first repetition ended before the stop
    text = (out / "summary.md").read_text()
    assert "**The loop stopped: AckLost" in text and "1 of 4 repetitions" in text and "not swapped in" in text
    for name in ("summary.json", "repetitions.csv", "session.png", "figure6.png"):
        assert (out / name).exists(), name


@pytest.mark.slow  # ~60 s: the same session as above, but the host is given the devices as a real rig's
def test_the_real_rig_path_talks_to_devices_it_did_not_start(tmp_path, user):
    from exolab.online_rig import RigProcess, RigSpec

    job = BP.OnlineJob(reps_task1=1, reps_task2=1, move_s=0.6, rest_s=0.35, hold_s=0.4, settle_s=1.0,
                       adapt_rest_s=1.5, support_windows=16)
    mm = _untrained_meta_model(user)
    reps, _, end = BP.timeline(job)
    plan = BP.Plan(tuple(reps), (0.0, 0.0, 10.0), job.move_s, job.rest_s, job.hold_s)
    lifts = tuple((r.t0, r.t1) for r in reps if r.task == "lift")
    rig = RigProcess(RigSpec(mm["user"], mm["traits"], mm["myo_cfg"], plan, lifts, 2.0, job.assist, end + 30.0))
    p = rig.ports
    ports = {"actuator": p["actuator"], "encoders": p["encoders"], "emg": ("127.0.0.1", p["emg"]),
             "aux": ("127.0.0.1", p["aux"])}
    lines = []
    try:
        t0 = rig.start(at=time.monotonic() + 25.0)  # the host compiles first; the wearer follows the cues
        s = BP.run(job, tmp_path / "real", mm=mm, ports=ports, t0=t0, log_fn=lines.append)
    finally:
        rig.kill()
    assert s["stopped"] == "done" and s["decoder_versions"] == [0, 1]
    assert sum("repetition 1: start moving" in line for line in lines) == 4  # a cue per repetition
    rows = s["repetitions"]
    assert all(np.isnan(r["rms_human_torque_nm"]) for r in rows)  # no real rig measures the wearer's torque
    assert all(r["rms_emg_mv"] > 0.01 and np.isfinite(r["trajectory_mse_deg2"]) for r in rows)
    assert s["plant_steps_skipped"] is None


def test_the_online_meta_decoder_is_the_main_jobs_decoder(tmp_path):
    """The online rig's decoder predicted absolute angles where `exolab personalize`'s predicts a correction to the
    encoders' extrapolation (tuned on the training users): online it was worse than holding the last reading."""
    from exolab import personalize

    mm = BP.meta_model(BP.OnlineJob(small_data=True, oracle=True), tmp_path)  # oracle: no meta-training
    desc = mm["dec"].describe()
    assert desc["residual"] == list(myo.ENCODER_CHANNELS)
    ds = myo_cache.dataset(mm["myo_cfg"], jax.random.PRNGKey(0))
    split = myo.scenario_split(ds, "new_users_new_movements", seed=0)
    st = stats(ds.tasks, split["train_tasks"], split["train_shots"])
    _, prior = personalize.decoder_prior("auto", ds.tasks, split, st, list(myo.ENCODER_CHANNELS),
                                         jax.random.fold_in(jax.random.PRNGKey(0), 4))
    assert desc["prior"] == [prior[0], prior[1], list(prior[2])] and prior[0] in ("velocity", "acceleration")


def test_the_rigs_encoder_board_sends_every_computed_plant_step_once_in_order():
    """The plant computes its 2 ms steps in bursts (up to a chunk per call); a board that read only the newest
    angles would send a staircase (the same reading for a whole burst) that no real 500 Hz encoder produces."""
    from exolab.online_rig import StepSamples

    s = StepSamples(np.zeros(3), maxlen=8)
    assert np.array_equal(s(), np.zeros(3))  # nothing computed yet: the start posture
    burst = np.arange(15, dtype=float).reshape(5, 3)
    s.put(burst)
    got = np.stack([s() for _ in range(7)])
    assert np.array_equal(got[:5], burst)  # every step once, in order
    assert np.array_equal(got[5:], burst[[-1, -1]])  # then the newest again while the plant is behind
    s.put(np.arange(30, dtype=float).reshape(10, 3))  # a board that fell behind loses the oldest rows only
    assert np.array_equal(s(), np.arange(6, 9, dtype=float))

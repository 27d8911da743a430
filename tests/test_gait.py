"""Gait-phase detection: loaders on the real files, labels and features, the synthetic walks, the LSTM's
gradients and training, heel-strike scoring, the stimulator link and the `exolab gait` job."""

import json
import pathlib
import socket
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bridge import stim
from exolab.cli import main
from learners import event_detection as ed
from learners import gait_train
from learners.networks.gait_lstm import GaitLSTM
from tasks import gait, gait_synth

DATA = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data"
needs_gaitmap = pytest.mark.skipif(not (DATA / "gaitmap_feet").exists(), reason=f"{DATA}/gaitmap_feet absent")
needs_mobgap = pytest.mark.skipif(not (DATA / "mobgap_lab").exists(), reason=f"{DATA}/mobgap_lab absent")


def _rec(hs, sides, n=50, bouts=None):
    hs = np.asarray(hs)
    return gait.GaitRecording("t", "t", 100.0, np.zeros((n, 2, 3)), ("l", "r"), hs, np.asarray(sides),
                              np.array(bouts if bouts is not None else [[hs[0], hs[-1]]]))


# --- loaders on the real files ---------------------------------------------------------------------------

@needs_gaitmap
def test_gaitmap_loader_real_file():
    r = gait.load_gaitmap(DATA / "gaitmap_feet")
    assert r.acc.shape == (7928, 2, 3) and r.fs == 204.8
    standing = np.linalg.norm(r.acc[:200], axis=2).mean(0)
    np.testing.assert_allclose(standing, 9.81, atol=0.5)  # m/s², gravity while standing still
    assert set(r.sides) == {0, 1} and np.mean(np.diff(r.sides) != 0) > 0.9  # feet mostly alternate
    assert len(r.bouts) == 2  # the two 20 m bouts, split at the turn
    y = gait.labels(r)
    left = r.heel_strikes[r.sides == 0][1]
    assert y[left] == 1 and y[left - 1] == 0 and y[0] == -1
    b1, b2 = gait.split_bouts(r)
    assert b1.heel_strikes[0] == 0 and b2.n_samples < r.n_samples


@needs_gaitmap
def test_resample_keeps_events_on_the_signal():
    r = gait.load_gaitmap(DATA / "gaitmap_feet")
    q = gait.resample(r, 100.0)
    assert abs(q.n_samples - r.n_samples * 100 / 204.8) <= 1
    np.testing.assert_allclose(q.heel_strikes / 100.0, r.heel_strikes / 204.8, atol=0.006)
    np.testing.assert_allclose(np.linalg.norm(q.acc[:100], axis=2).mean(0), 9.81, atol=0.5)


@needs_mobgap
def test_mobgap_loader_real_files():
    one = gait.load_mobgap(DATA / "mobgap_lab", "001")
    two = gait.load_mobgap(DATA / "mobgap_lab", "002")
    assert len(one) == 3 and len(two) == 1  # 002's short trials have no INDIP reference and are skipped
    for r in one + two:
        assert r.acc.shape[1:] == (1, 3) and r.fs == 100.0
        assert 8.5 < np.linalg.norm(r.acc, axis=2).mean() < 11.0  # g converted to m/s²
        assert 0 <= r.heel_strikes.min() and r.heel_strikes.max() < r.n_samples
        assert set(np.unique(gait.labels(r))) == {-1, 0, 1}


def test_missing_files_say_where_to_put_them(tmp_path):
    with pytest.raises(FileNotFoundError, match="gaitmap"):
        gait.load_gaitmap(tmp_path)
    with pytest.raises(FileNotFoundError, match="mobgap"):
        gait.load_mobgap(tmp_path, "001")


# --- labels, features, windows ---------------------------------------------------------------------------

def test_labels_switch_at_each_heel_strike():
    y = gait.labels(_rec([10, 20, 30], [0, 1, 0]))
    assert (y[:10] == -1).all() and (y[10:20] == 1).all() and (y[20:30] == 0).all()
    assert y[30] == 1 and (y[31:] == -1).all()


def test_features_and_rescaler():
    acc = np.random.default_rng(0).normal(size=(100, 2, 3))
    f = gait.features(acc)
    assert f.shape == (100, 8)
    np.testing.assert_allclose(f[:, :3], acc[:, 0], rtol=1e-6)
    np.testing.assert_allclose(f[:, 6], np.linalg.norm(acc[:, 0], axis=1), rtol=1e-6)
    assert gait.features(acc[:, :1]).shape == (100, 4)
    s = gait.Rescaler.fit(f)
    g = s(f)
    np.testing.assert_allclose(g.min(0), -1, atol=1e-6)
    np.testing.assert_allclose(g.max(0), 1, atol=1e-6)


def test_windows_are_causal_and_labelled_by_their_last_sample():
    x = np.arange(60, dtype=np.float32)[:, None] * np.ones((1, 8), np.float32)
    y = gait.labels(_rec([10, 30], [0, 1], n=60))
    w, lab, ends = gait.windows(x, y, 5)
    assert w.shape[1:] == (5, 8) and ends[0] == 10
    np.testing.assert_array_equal(w[:, -1, 0], ends)
    np.testing.assert_array_equal(lab, y[ends])
    with pytest.raises(ValueError, match="shorter"):
        gait.windows(x[:3], y[:3], 5)


# --- synthetic walks -------------------------------------------------------------------------------------

def test_synthetic_walk_is_deterministic_and_shaped():
    a, b = gait_synth.walk(3, 1, 30), gait_synth.walk(3, 1, 30)
    np.testing.assert_array_equal(a.acc, b.acc)
    np.testing.assert_array_equal(a.heel_strikes, b.heel_strikes)
    c = gait_synth.walk(4, 1, 30)
    assert not np.array_equal(a.heel_strikes, c.heel_strikes)
    assert a.acc.shape == (3000, 2, 3) and np.isfinite(a.acc).all()
    assert (np.diff(a.sides) != 0).all()  # left and right strictly alternate
    standing = np.linalg.norm(a.acc[: a.heel_strikes[0] - 50], axis=2).mean()
    assert abs(standing - 9.81) < 0.5


def test_synthetic_gait_severity_brings_freezing_and_short_steps():
    healthy = [gait_synth.walk(s, s, 60, 0.0) for s in range(4)]
    pd_ = [gait_synth.walk(s, s, 60, 1.0) for s in range(4)]
    cadence = lambda rs: np.median(np.concatenate([np.diff(r.heel_strikes) for r in rs]))  # noqa: E731
    assert cadence(pd_) < cadence(healthy)  # shuffling: shorter, quicker steps
    longest = lambda rs: max(np.diff(r.heel_strikes).max() for r in rs) / 100.0  # noqa: E731
    assert longest(pd_) > 1.5  # a freezing episode without heel strikes
    with pytest.raises(ValueError, match="severity"):
        gait_synth.walk(0, 0, 30, 1.5)


def test_heel_strike_impacts_are_in_the_signal():
    r = gait_synth.walk(0, 0, 40, 0.0)
    jerk = np.abs(np.diff(r.acc[:, :, 2], axis=0))
    near = np.zeros(r.n_samples - 1, bool)
    for h in r.heel_strikes:
        near[h:h + 5] = True
    assert jerk[near].mean() > 3 * jerk[~near].mean()


# --- the LSTM --------------------------------------------------------------------------------------------

def test_lstm_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        model = GaitLSTM(units=4, dtype=jnp.float64)
        x = jax.random.normal(jax.random.PRNGKey(0), (3, 6, 8), jnp.float64)
        y = jnp.array([0, 1, 1])
        params = model.init(jax.random.PRNGKey(1), x)["params"]
        loss = lambda p: gait_train._loss(model, p, x, y)[0]  # noqa: E731
        g = jax.grad(loss)(params)
        d = jax.tree.map(lambda p: jax.random.normal(jax.random.PRNGKey(2), p.shape, jnp.float64), params)
        eps = 1e-6
        plus = loss(jax.tree.map(lambda p, v: p + eps * v, params, d))
        minus = loss(jax.tree.map(lambda p, v: p - eps * v, params, d))
        fd = (plus - minus) / (2 * eps)
        analytic = sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(d), strict=True))
        np.testing.assert_allclose(analytic, fd, rtol=1e-6)


def test_lstm_learns_gait_phase_on_synthetic_walks():
    train = [gait_synth.walk(s, s, 40, 0.3) for s in range(3)]
    test = gait_synth.walk(50, 40, 40, 0.3)
    scaler = gait.Rescaler.fit(np.concatenate([gait.features(r.acc) for r in train]))
    xs, ys = zip(*[gait.windows(scaler(gait.features(r.acc)), gait.labels(r), 40, 2)[:2] for r in train],
                 strict=True)
    fitted = gait_train.fit(np.concatenate(xs), np.concatenate(ys),
                            gait_train.GaitTrainConfig(units=24, epochs=4), jax.random.PRNGKey(0), progress=False)
    x, y, _ = gait.windows(scaler(gait.features(test.acc)), gait.labels(test), 40)
    acc = np.mean(gait_train.predict(fitted, x) == y)
    assert acc > 0.75, acc  # chance is ~0.5
    assert fitted.curves["val_acc"].max() > 0.75


def test_plateau_schedule_divides_lr_by_5_down_to_the_floor():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(400, 5, 8)).astype(np.float32), rng.integers(0, 2, 400)  # nothing to learn
    cfg = gait_train.GaitTrainConfig(units=4, epochs=12, plateau_patience=1)
    lr = gait_train.fit(x, y, cfg, jax.random.PRNGKey(0), progress=False).curves["lr"]
    assert lr[0] == pytest.approx(1e-3) and lr.min() == pytest.approx(1e-4, rel=1e-5)
    ratios = lr[1:][lr[1:] < lr[:-1]] / lr[:-1][lr[1:] < lr[:-1]]
    assert np.all((np.isclose(ratios, 0.2, rtol=1e-4)) | (np.isclose(lr[1:][lr[1:] < lr[:-1]], 1e-4, rtol=1e-4)))


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="labels"):
        gait_train.fit(np.zeros((100, 4, 8)), np.full(100, -1), progress=False)
    with pytest.raises(ValueError, match="too few"):
        gait_train.fit(np.zeros((10, 4, 8)), np.zeros(10, int), progress=False)


# --- heel-strike scoring ---------------------------------------------------------------------------------

def test_switches_debounce():
    pred = np.array([-1, 0, 0, 1, 0, 0, 1, 1, 1, 0])
    idx, cls = ed.switches(pred, 1)
    np.testing.assert_array_equal(idx, [3, 4, 6, 9])
    idx, cls = ed.switches(pred, 2)
    np.testing.assert_array_equal(idx, [7])  # the 1-sample blip is ignored; stamped when confirmed
    np.testing.assert_array_equal(cls, [1])


def test_scores_perfect_shifted_and_missed():
    r = gait_synth.walk(1, 1, 30, 0.0)
    y = gait.labels(r)
    perfect = ed.scores(y, r.heel_strikes, r.sides, r.fs)
    assert perfect["precision"] == perfect["recall"] == 1.0 and np.all(perfect["delays_ms"] == 0)
    late = ed.scores(np.r_[np.full(3, -1), y[:-3]], r.heel_strikes, r.sides, r.fs)
    assert late["recall"] == 1.0 and np.allclose(late["delays_ms"], 30.0)
    too_late = ed.scores(np.r_[np.full(6, -1), y[:-6]], r.heel_strikes, r.sides, r.fs)
    assert too_late["recall"] == 0.0 and too_late["precision"] == 0.0
    flipped = ed.scores(np.where(y >= 0, 1 - y, -1), r.heel_strikes, r.sides, r.fs)
    assert flipped["recall"] == 0.0  # a switch to the wrong node is not a detection


# --- the stimulator link ---------------------------------------------------------------------------------

def test_command_roundtrip_and_corruption():
    c = stim.Command(2, True, 7, 1.5)
    assert stim.Command.unpack(c.pack()) == c and len(c.pack()) == stim.SIZE == 22
    with pytest.raises(ValueError, match="corrupt"):
        stim.Command.unpack(b"XXXX" + c.pack()[4:])


def test_schedule_pulses_at_50_hz_only_while_active():
    pred = np.r_[np.full(10, -1), np.zeros(50, int), np.ones(30, int)]
    p1, p2 = stim.schedule(pred, 100.0)
    np.testing.assert_allclose(np.diff(p1), 0.02)
    assert p1[0] == pytest.approx(0.1) and p1[-1] < 0.6 and len(p1) == 25
    assert p2[0] == pytest.approx(0.6) and len(p2) == 15


def test_parent_drives_two_child_nodes_over_tcp():
    nodes = [stim.ChildNode(), stim.ChildNode()]
    parent = stim.Parent((nodes[0].port, nodes[1].port), keepalive_s=np.inf)
    for c in [-1, 0, 0, 1, 1, 0, -1]:
        parent.update(c)
    parent.close()
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and (len(nodes[0].commands()) < 5 or len(nodes[1].commands()) < 4):
        time.sleep(0.01)
    assert [c.on for c in nodes[0].commands()] == [False, True, False, True, False, False]
    assert [c.on for c in nodes[1].commands()] == [False, True, False, False]
    assert all(c.freq_hz == 50 for c in nodes[0].commands())


def test_child_node_stops_when_the_parent_goes_silent_or_sends_garbage():
    node = stim.ChildNode(timeout_s=0.2)
    sock = socket.create_connection(("127.0.0.1", node.port))
    sock.sendall(stim.Command(1, True).pack())
    deadline = time.monotonic() + 2
    while not node.on and time.monotonic() < deadline:
        time.sleep(0.01)
    assert node.on
    time.sleep(0.5)  # parent silent for longer than the timeout
    assert not node.on and any(why == "timeout" for _, why in node.log)
    sock.sendall(stim.Command(1, True, 1).pack())
    time.sleep(0.05)
    sock.sendall(b"\x00garbage!" + stim.Command(1, True, 2).pack())  # junk, then a good frame
    deadline = time.monotonic() + 2
    while len(node.commands()) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert any(why == "corrupt" for _, why in node.log)
    assert [c.seq for c in node.commands()] == [0, 1, 2]  # resynchronised on the next frame
    sock.close()
    deadline = time.monotonic() + 2
    while node.on and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not node.on  # link closed → safe state
    node.close()


# --- the job ---------------------------------------------------------------------------------------------

def test_gait_cli_small_run(tmp_path, capsys):
    out = tmp_path / "gait"
    rc = main(["gait", "--epochs", "1", "--train-walks", "1", "--test-walks", "1", "--walk-s", "20",
               "--units", "8", "--out", str(out)])
    assert rc == 0
    for f in ("results.csv", "results.md", "summary.json", "trace_synthetic.png", "stimulation.png",
              "delays.png", "confusion_synthetic.png"):
        assert (out / f).exists(), f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stim_demo"]["matches_schedule"] is True
    assert 0.0 <= summary["results"][0]["accuracy"] <= 1.0
    assert "tested on" in capsys.readouterr().out


def test_gait_cli_refuses_a_folder_without_data(tmp_path, capsys):
    assert main(["gait", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "gaitmap_feet" in capsys.readouterr().err


def test_exported_gait_model_matches_and_needs_neither_flax_nor_optax(tmp_path):
    import subprocess
    import sys

    from exolab import gait as gait_job

    r = gait_synth.walk(0, 0, 20)
    feats = gait.features(r.acc)
    scaler = gait.Rescaler.fit(feats)
    x, y, _ = gait.windows(scaler(feats), gait.labels(r), 40, 2)
    fitted = gait_train.fit(x, y, gait_train.GaitTrainConfig(units=4, epochs=1), progress=False)
    gait_job.export_model(tmp_path / "model", fitted, scaler, gait_job.GaitJob())
    raw, _, _ = gait.windows(feats, gait.labels(r), 40, 2)  # the export takes raw features
    np.save(tmp_path / "raw.npy", raw[:64])
    np.save(tmp_path / "want.npy", gait_train.predict(fitted, x[:64]))
    code = ("import sys, numpy as np; from learners import export; "
            f"f = export.load({str(tmp_path / 'model')!r}); "
            f"got = f(np.load({str(tmp_path / 'raw.npy')!r})).argmax(-1); "
            f"assert (got == np.load({str(tmp_path / 'want.npy')!r})).all(), got; "
            "assert 'flax' not in sys.modules and 'optax' not in sys.modules, 'imported flax/optax'; "
            "print(f.manifest['sample_hz'], f.manifest['network']['units'])")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=pathlib.Path(__file__).parents[1])
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["100.0", "4"]

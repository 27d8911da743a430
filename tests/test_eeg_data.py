"""BCI IV 2a loaders on files written in exactly the distributed formats, the synthetic generator,
preprocessing, and the evaluation splits (leakage)."""

from __future__ import annotations

import numpy as np
import pytest
from eeg_files import write_gdf, write_npz
from scipy.io import savemat

from tasks import eeg as EEG
from tasks import eeg_preprocess as PP
from tasks import eeg_splits as SP
from tasks import eeg_synth


@pytest.fixture(scope="module")
def rec():
    return eeg_synth.recording(0, 1, 0)


def _head(rec, seconds=90):
    """The first `seconds` of a recording with the events that fit (complete trials only)."""
    n = int(seconds * EEG.FS_HZ)
    keep = rec.event_pos < n - 8 * EEG.FS_HZ
    return rec.signals[:n], rec.event_type[keep], rec.event_pos[keep], rec.event_dur[keep]


def test_synthetic_shape_events_and_determinism(rec):
    assert rec.signals.shape[1] == 25 and rec.signals.dtype == np.float32 and np.isfinite(rec.signals).all()
    t = EEG.trials(rec)
    assert t.x.shape == (288, 22, 1500) and np.bincount(t.y).tolist() == [72] * 4
    assert 0 < t.rejected.sum() < 288  # muscle bursts during imagery get the expert mark
    again = eeg_synth.recording(0, 1, 0)
    np.testing.assert_array_equal(again.signals[:5000], rec.signals[:5000])
    assert not np.allclose(eeg_synth.recording(1, 1, 0).signals[:5000], rec.signals[:5000])
    mi = EEG.trials(rec, EEG.WINDOW_MI_S, exclude_rejected=True)
    assert mi.x.shape[2] == 1000 and len(mi) == 288 - t.rejected.sum()


def test_synthetic_erd_is_contralateral(rec):
    """Mu power at C4 drops during left-hand imagery relative to right-hand imagery, and C3 the reverse."""
    t = EEG.trials(rec, EEG.WINDOW_MI_S, exclude_rejected=True)
    mu = PP.filter_trials(t.x, band=(8.0, 13.0), notch=None)
    power = np.log(mu.var(-1))
    c3, c4 = EEG.EEG_CHANNELS.index("C3"), EEG.EEG_CHANNELS.index("C4")
    left, right = t.y == 0, t.y == 1
    assert power[left, c4].mean() < power[right, c4].mean()
    assert power[right, c3].mean() < power[left, c3].mean()


def test_npz_and_gdf_load_the_same(tmp_path, rec):
    s, typ, pos, dur = _head(rec)
    write_npz(tmp_path / "A01T.npz", s, typ, pos, dur)
    write_gdf(tmp_path / "A01T.gdf", s, typ, pos, dur)
    a = EEG.load_npz(tmp_path / "A01T.npz")
    b = EEG.load_gdf(tmp_path / "A01T.gdf")
    assert (a.subject, a.session, b.subject, b.session) == (1, 0, 1, 0)
    np.testing.assert_array_equal(a.event_type, b.event_type)
    np.testing.assert_array_equal(a.event_pos, pos)
    np.testing.assert_array_equal(b.event_pos, pos)
    np.testing.assert_allclose(b.signals[: len(s)], s, atol=0.01 * np.abs(s).max() / 100)  # int16 quantisation
    ta, tb = EEG.trials(a), EEG.trials(b)
    np.testing.assert_array_equal(ta.y, tb.y)
    assert len(ta) == int(np.sum(typ == EEG.EV_TRIAL)) > 5
    # the folder loader prefers the .npz
    assert EEG.load_bciiv2a(tmp_path, 1, 0).signals.shape == a.signals.shape


def test_unknown_cues_need_the_label_file(tmp_path, rec):
    s, typ, pos, dur = _head(rec)
    true = EEG.trials(EEG.Recording(s, typ, pos, dur, 1, 1)).y
    typ_e = np.where(np.isin(typ, EEG.EV_CUES), EEG.EV_UNKNOWN_CUE, typ)
    write_npz(tmp_path / "A01E.npz", s, typ_e, pos, dur)
    with pytest.raises(ValueError, match="classlabel"):
        EEG.trials(EEG.load_bciiv2a(tmp_path, 1, 1))
    savemat(tmp_path / "A01E.mat", {"classlabel": (true + 1)[:, None]})
    np.testing.assert_array_equal(EEG.trials(EEG.load_bciiv2a(tmp_path, 1, 1)).y, true)


def test_rejected_trials_excluded_on_request(tmp_path, rec):
    s, typ, pos, dur = _head(rec)
    starts = pos[typ == EEG.EV_TRIAL]
    typ2 = np.concatenate([typ, [EEG.EV_REJECTED]])
    pos2 = np.concatenate([pos, [starts[1]]])
    dur2 = np.concatenate([dur, [1500]])
    write_gdf(tmp_path / "A02T.gdf", s, typ2, pos2, dur2)
    t = EEG.trials(EEG.load_gdf(tmp_path / "A02T.gdf"))
    assert t.rejected.tolist() == [i == 1 for i in range(len(t))]
    assert len(EEG.trials(EEG.load_gdf(tmp_path / "A02T.gdf"), exclude_rejected=True)) == len(t) - 1
    art = np.zeros(len(starts), int)
    art[0] = 1
    write_npz(tmp_path / "A02E.npz", s, typ, pos, dur, artifacts=art)
    assert EEG.trials(EEG.load_npz(tmp_path / "A02E.npz")).rejected[0]


def test_missing_and_malformed_files_say_what_to_do(tmp_path, rec):
    with pytest.raises(FileNotFoundError, match="--data DIR"):
        EEG.load_bciiv2a(tmp_path, 3, 0)
    with pytest.raises(FileNotFoundError, match="A01T.gdf"):
        EEG.load_gdf(tmp_path / "nope.gdf")
    np.savez(tmp_path / "A04T.npz", s=np.zeros((10, 25)))
    with pytest.raises(ValueError, match="missing keys"):
        EEG.load_npz(tmp_path / "A04T.npz")
    s, typ, pos, dur = _head(rec)
    write_npz(tmp_path / "A05T.npz", s[:, :22], typ, pos, dur)
    with pytest.raises(ValueError, match="22 EEG \\+ 3 EOG"):
        EEG.load_npz(tmp_path / "A05T.npz")


def test_nan_samples_are_interpolated(rec):
    s, typ, pos, dur = _head(rec)
    s = s.copy()
    s[3000:3010, 4] = np.nan
    t = EEG.trials(EEG.Recording(s, typ, pos, dur, 1, 0))
    assert np.isfinite(t.x).all()


def test_filters_remove_line_noise_and_drift():
    fs, n = 250.0, 1500
    t = np.arange(n) / fs
    x = np.sin(2 * np.pi * 10 * t) + 3 * np.sin(2 * np.pi * 50 * t) + 5 * t  # mu, line noise, a drift
    y = PP.filter_trials(np.tile(x, (1, 2, 1)))[0, 0]
    amp = lambda z, f: 2 * np.abs(np.fft.rfft(z)[int(f * n / fs)]) / n  # noqa: E731
    assert amp(y, 50) < 0.03 * 3 and abs(amp(y, 10) - 1) < 0.05  # line noise down ≥ 30 dB, mu kept
    assert abs(y.mean()) < 0.1  # the drift (mean 15) is gone
    with pytest.raises(ValueError, match="too short"):
        PP.filter_trials(np.zeros((1, 2, 10)))


def test_standardiser_uses_training_data_only():
    rng = np.random.default_rng(0)
    train = rng.normal(3.0, 2.0, (20, 4, 100))
    test = rng.normal(-5.0, 9.0, (20, 4, 100))
    st = PP.Standardiser.fit(train)
    np.testing.assert_allclose(st.mean, 3.0, atol=0.1)
    z = st(test)  # transformed with the training statistics, not re-centred
    assert z.mean() < -3.5


def _pooled(n_subjects=4, per=12):
    """Trials without signals: subject × session × per trials."""
    subj = np.repeat(np.arange(1, n_subjects + 1), 2 * per)
    sess = np.tile(np.repeat([0, 1], per), n_subjects)
    y = np.tile(np.arange(4), n_subjects * 2 * per // 4)
    return EEG.Trials(np.zeros((len(y), 1, 1), np.float32), y, np.zeros(len(y), bool), subj, sess)


def test_splits_never_leak():
    t = _pooled()
    within = SP.within_subject(t)
    SP.check_no_leakage(t, within, cross_subject=False)
    for f in within:
        assert set(t.subject[np.concatenate([f.train, f.val, f.test])]) == {int(f.name[1:])}
        assert (t.session[f.train] == 0).all() and (t.session[f.test] == 1).all()
        assert len(set(np.bincount(t.y[f.val], minlength=4))) == 1  # stratified: every class equally
    loso = SP.leave_one_subject_out(t)
    SP.check_no_leakage(t, loso, cross_subject=True)
    for f in loso:
        test_subject = set(t.subject[f.test])
        assert len(test_subject) == 1
        assert not test_subject & set(t.subject[f.train]) and not test_subject & set(t.subject[f.val])
        assert set(t.subject[f.val]).isdisjoint(t.subject[f.train])
        assert f.train.size + f.val.size + f.test.size == len(t)


def test_leakage_checker_catches_leaks():
    t = _pooled()
    f = SP.leave_one_subject_out(t)[0]
    with pytest.raises(AssertionError, match="share trials"):
        SP.check_no_leakage(t, [SP.Fold("bad", f.train, f.val, np.concatenate([f.test, f.train[:1]]))], False)
    leaky = SP.Fold("leaky", np.union1d(f.train, f.test[:1]), f.val, f.test[1:])  # one test-subject trial
    SP.check_no_leakage(t, [leaky], cross_subject=False)  # no shared trial…
    with pytest.raises(AssertionError, match="test subject"):  # …but the subject is shared
        SP.check_no_leakage(t, [leaky], cross_subject=True)


def test_stack_pads_with_own_trials():
    t = _pooled()
    folds = SP.within_subject(t)
    st = SP.stack(folds, batch=8)
    assert st["train"].shape[1] % 8 == 0
    for i, f in enumerate(folds):
        assert set(st["train"][i]) == set(f.train) and st["train_mask"][i].sum() == f.train.size
        assert set(st["test"][i]) == set(f.test)
    with pytest.raises(ValueError, match="batch size"):
        SP.stack(folds, batch=1000)

"""Evaluation protocols on EEGMMIDB-shaped trials (subject × run): which trials each fold trains, validates
and tests on, and that neither a test run's trials nor its statistics reach training or normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from exolab import bci, bci_baselines
from learners import eeg_baselines as EB
from learners import eeg_train as ET
from tasks import eeg as EEG
from tasks import eeg_preprocess as PP
from tasks import eeg_splits as SP
from tasks.eegmmidb import RUN_CLASSES


def _runs(n_subjects=4, per_run=10, w=160, seed=0):
    """EEGMMIDB-shaped trials: every subject has the six imagery runs, per_run cues each, random signals."""
    rng = np.random.default_rng(seed)
    subj, run, y = [], [], []
    for s in range(1, n_subjects + 1):
        for r, pair in RUN_CLASSES.items():
            subj += [s] * per_run
            run += [r] * per_run
            y += [pair[i % 2] for i in range(per_run)]
    n = len(y)
    return EEG.Trials(rng.normal(0, 10, (n, 4, w)).astype(np.float32), np.array(y, np.int32), np.zeros(n, bool),
                      np.array(subj), np.array(run))


def test_split_by_run_tests_only_later_runs():
    t = _runs()
    folds = SP.within_subject_by_run(t)
    SP.check_no_leakage(t, folds, cross_subject=False, by_run=True)
    for f in folds:
        assert set(t.session[f.test]) == {12, 14} and set(t.session[np.r_[f.train, f.val]]) == {4, 6, 8, 10}
        assert len(set(t.subject[np.r_[f.train, f.val, f.test]])) == 1
    with pytest.raises(ValueError, match="test runs"):
        SP.within_subject_by_run(t.select(t.session < 12))


def test_leakage_checker_catches_a_test_run_trial_in_training():
    t = _runs()
    f = SP.within_subject_by_run(t)[0]
    leaky = SP.Fold("leaky", np.r_[f.train, f.test[:1]], f.val, f.test[1:])  # no shared trial, a shared run
    SP.check_no_leakage(t, [leaky], cross_subject=False)
    with pytest.raises(AssertionError, match=r"test run\(s\)"):
        SP.check_no_leakage(t, [leaky], cross_subject=False, by_run=True)


def test_five_fold_tests_every_trial_once_and_the_study_protocols_are_refused_by_the_checker():
    t = _runs()
    folds = SP.five_fold(t)
    SP.check_no_leakage(t, folds, cross_subject=False)
    assert np.array_equal(np.sort(np.concatenate([f.test for f in folds])), np.arange(len(t)))
    for make in (SP.study_within, SP.study_pooled):
        with pytest.raises(AssertionError, match="validation/test share"):
            SP.check_no_leakage(t, make(t), cross_subject=False)
    pooled, held = SP.study_pooled(t)
    assert set(t.subject[held.test]) == {4} and 4 not in set(t.subject[pooled.train])
    assert np.array_equal(pooled.test, pooled.val) and np.array_equal(pooled.train, held.train)
    assert {k: len(v) for k, v in {p: bci.folds_for(p, t, 0, by_run=True) for p in bci.PROTOCOLS}.items()} == {
        "within": 4, "cross": 4, "cv5": 20, "study_within": 4, "study_pooled": 2}


def test_normalisation_statistics_come_from_training_trials_only():
    t = _runs()
    folds = SP.within_subject_by_run(t)
    st = SP.stack(folds, 8)
    mean, std = ET.fold_statistics(t.x, st)
    poisoned = t.x.copy()
    test = np.concatenate([f.test for f in folds])
    poisoned[test] = poisoned[test] * 1e3 + 1e4  # a test run's statistics would move both
    mean2, std2 = ET.fold_statistics(poisoned, st)
    np.testing.assert_array_equal(mean, mean2)
    np.testing.assert_array_equal(std, std2)
    assert not np.allclose(mean, ET.fold_statistics(poisoned, SP.stack(SP.five_fold(t), 8))[0][:4])


def test_offline_filtering_treats_each_trial_alone():
    x = np.random.default_rng(1).normal(0, 1, (5, 3, 400)).astype(np.float32)
    whole = PP.filter_trials(x, fs=160.0, notch=60.0)
    np.testing.assert_allclose(whole[2], PP.filter_trials(x[2:3], fs=160.0, notch=60.0)[0], atol=1e-5)


class _Recorder:
    """A stand-in pipeline that refuses to be fitted on a poisoned (NaN) trial and predicts class 0."""

    def fit(self, x, y):
        assert np.isfinite(x).all(), "a test trial reached training"
        return self

    def predict(self, x):
        return np.zeros(len(x), int)


@pytest.mark.parametrize("protocol", ["within", "cross", "cv5", "study_pooled"])
def test_baselines_never_fit_on_test_trials(protocol, monkeypatch, tmp_path):
    t = _runs()
    folds = bci.folds_for(protocol, t, 0, by_run=True)
    monkeypatch.setattr(EB, "make_pipeline", lambda name: _Recorder())
    for f in folds:  # one fold at a time: its test trials poisoned, its training must stay clean
        x = t.x.copy()
        x[f.test] = np.nan
        poisoned = EEG.Trials(x, t.y, t.rejected, t.subject, t.session)
        rows = bci_baselines.run(poisoned, 160.0, {protocol: [f]}, tmp_path, n_perm=2, classes=("a", "b", "c", "d"))
        assert {r["n_test"] for r in rows} == {f.test.size}
    assert (tmp_path / "confusion_baselines.png").is_file()


def test_causal_filtering_never_looks_ahead():
    x = np.random.default_rng(2).normal(0, 1, (2, 3, 400)).astype(np.float32)
    head = PP.filter_trials(x[..., :300], fs=160.0, notch=60.0, causal=True)
    np.testing.assert_allclose(PP.filter_trials(x, fs=160.0, notch=60.0, causal=True)[..., :300], head, atol=1e-5)
    assert not np.allclose(PP.filter_trials(x, fs=160.0, notch=60.0)[..., :300],
                           PP.filter_trials(x[..., :300], fs=160.0, notch=60.0), atol=1e-3)  # zero-phase does

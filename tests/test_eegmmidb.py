"""The EEGMMIDB loader: the real files in ../shared/data (skipped when absent), and missing runs or
annotations refused with a message that says what to do."""

from __future__ import annotations

import pathlib

import mne
import numpy as np
import pytest

from tasks import eeg as EEG
from tasks import eegmmidb as EMI

DATA = pathlib.Path(__file__).parents[2] / "shared" / "data" / "eegmmidb"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"the EEGMMIDB files are not at {DATA}")


@needs_data
def test_real_subject_loads_with_the_four_imagery_classes():
    t = EMI.load(DATA, [1])
    assert t.x.shape == (90, 22, 640) and t.x.dtype == np.float32 and np.isfinite(t.x).all()
    assert 5 < t.x.std() < 200  # µV, not V
    assert sorted(set(t.session.tolist())) == list(EMI.IMAGERY_RUNS) and (t.subject == 1).all()
    hands = np.isin(t.session, (4, 8, 12))
    assert set(t.y[hands].tolist()) == {0, 1} and set(t.y[~hands].tolist()) == {2, 3}
    assert hands.sum() == 45 and np.bincount(t.y, minlength=4).sum() == 90
    # a later cue of run 4 is the same samples as MNE's own epoching of the raw file
    raw = EMI.read_run(DATA / "S001R04.edf")
    ev, _ = mne.events_from_annotations(raw, event_id={"T1": 1, "T2": 2}, verbose="error")
    np.testing.assert_allclose(t.x[3], raw.get_data()[:, ev[3, 0]: ev[3, 0] + 640] * 1e6, rtol=1e-6)
    assert EMI.subject_ids(DATA) == [1, 2, 3, 4] and EMI.is_eegmmidb(DATA)


@needs_data
def test_all_channels_and_resampling_to_250_hz():
    raw = EMI.read_run(DATA / "S002R06.edf", channels="all", fs=250.0)
    assert len(raw.ch_names) == 64 and raw.info["sfreq"] == 250.0 and "C3" in raw.ch_names
    t = EMI.run_trials(raw, 2, 6)
    assert t.x.shape == (15, 64, 1000) and set(t.y.tolist()) <= {2, 3}
    assert EMI.read_run(DATA / "S002R06.edf").ch_names == list(EEG.EEG_CHANNELS)
    assert EMI.adjacency(raw.ch_names).shape == (64, 64)


@needs_data
def test_a_subject_recorded_at_128_hz_is_resampled_to_the_rate_of_the_others(tmp_path, monkeypatch):
    """S088, S092 and S100 were recorded at 128 Hz: their trials must come out at 160 Hz like everyone's."""
    read = mne.io.read_raw_edf

    def at_128_hz(path, **kw):
        raw = read(path, **kw)
        return raw.resample(128.0, verbose="error") if "S088" in str(path) else raw

    for r in EMI.IMAGERY_RUNS:
        (tmp_path / f"S088R{r:02d}.edf").symlink_to(DATA / f"S001R{r:02d}.edf")
    monkeypatch.setattr(mne.io, "read_raw_edf", at_128_hz)
    assert EMI.read_run(tmp_path / "S088R04.edf").info["sfreq"] == EMI.FS_HZ
    t = EMI.load(tmp_path)
    assert t.x.shape == (90, 22, 640) and (t.subject == 88).all()
    ref = EMI.load(DATA, [1])
    np.testing.assert_array_equal(t.y, ref.y)
    # the 128 Hz detour keeps the EEG band: the trials correlate with the 160 Hz originals
    assert np.corrcoef(t.x.ravel(), ref.x.ravel())[0, 1] > 0.9


@needs_data
def test_a_real_run_without_cue_annotations_is_refused():
    raw = EMI.read_run(DATA / "S003R08.edf")
    raw.set_annotations(raw.annotations[raw.annotations.description == "T0"])
    with pytest.raises(ValueError, match=r"lack \['T1', 'T2'\].*PhysioNet"):
        EMI.run_trials(raw, 3, 8)


def _raw(descriptions, n_s=60.0, fs=160.0):
    info = mne.create_info(list(EEG.EEG_CHANNELS), fs, "eeg")
    raw = mne.io.RawArray(np.random.default_rng(0).normal(0, 1e-5, (22, int(n_s * fs))), info, verbose="error")
    raw.set_annotations(mne.Annotations(np.arange(len(descriptions)) * 4.2, 4.1, descriptions))
    return raw


def test_run_trials_maps_cues_to_classes_and_refuses_missing_annotations():
    t = EMI.run_trials(_raw(["T0", "T2", "T0", "T1", "T2"]), 7, 10)  # run 10: T1 both fists, T2 both feet
    assert t.y.tolist() == [2, 3, 2] and t.x.shape == (3, 22, 640) and (t.session == 10).all()
    assert EMI.run_trials(_raw(["T1", "T2"]), 7, 4).y.tolist() == [0, 1]  # run 4: left, right fist
    with pytest.raises(ValueError, match=r"lack \['T2'\]"):
        EMI.run_trials(_raw(["T0", "T1"]), 7, 4)
    with pytest.raises(ValueError, match="not a motor-imagery run"):
        EMI.run_trials(_raw(["T1", "T2"]), 7, 3)
    with pytest.raises(ValueError, match="outside the recording"):
        EMI.run_trials(_raw(["T1", "T2"], n_s=6.0), 7, 4)


def test_missing_runs_are_named(tmp_path):
    (tmp_path / "S005").mkdir()
    for r in (4, 6, 8):  # PhysioNet's own layout: one folder per subject
        (tmp_path / "S005" / f"S005R{r:02d}.edf").write_bytes(b"")
    assert EMI.subject_ids(tmp_path) == [5]
    with pytest.raises(FileNotFoundError, match="S005R10.edf, S005R12.edf, S005R14.edf.*R04, R06"):
        EMI.load(tmp_path)
    with pytest.raises(FileNotFoundError, match="no S###R##.edf"):
        EMI.load(tmp_path / "S005", subjects=[])
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        EMI.load(tmp_path / "nope")
    assert not EMI.is_eegmmidb(tmp_path / "nope")


@needs_data
def test_bci_job_on_a_real_subject_writes_baselines_decoders_and_mcnemar(tmp_path):
    """The batch job's tiny version: one subject split by run, the baselines with permutation chance, EEGNet
    under Adam and RAdam for one epoch, McNemar between the two on the same test trials."""
    from exolab import bci

    job = bci.BCIJob(data=str(DATA), subjects=1, protocols=("within",), decoders=("eegnet",),
                     optimizers=("adam", "radam"), epochs=1, batch=16, permutations=2)
    summary = bci.run(job, tmp_path)
    assert {(r["optimizer"], r["fold"], r["n_test"]) for r in summary["results"]} == {("adam", "S1", 30),
                                                                                      ("radam", "S1", 30)}
    md = (tmp_path / "baselines.md").read_text()
    assert "| within | CSP + LDA |" in md and "| within | TS + LR |" in md and "chance" in md
    (mc,) = summary["mcnemar"]
    assert mc["a"]["optimizer"] != mc["b"]["optimizer"] and {"chi2", "p_chi2", "p"} <= set(mc)
    assert "demo" not in summary  # the demo needs BCI IV 2a-shaped (250 Hz, 50 Hz mains) windows

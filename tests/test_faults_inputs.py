"""Fault injection on what users hand in (issue 39's "checkpoints" and "CLI and loaders" rows): a tuple in a run
description, an --out that is a file, damaged data files. Each fault is refused at once with what was wrong and
what to do; from the CLI, `error: …` and exit 2."""

from __future__ import annotations

import dataclasses
import json
import pathlib
from types import SimpleNamespace

import jax
import numpy as np
import pytest
from eeg_files import write_npz
from scipy.io import savemat
from test_maml import _pools, mlp, mlp_init, sinusoid_tasks

from exolab import scenarios
from exolab.cli import main
from learners.checkpoint import Checkpointer
from learners.maml import MAMLConfig, make_maml
from learners.meta_train import train
from tasks import eeg as EEG
from tasks import eeg_synth, gait, ninapro

# --- run descriptions: what a resume compares is what was saved, after JSON ------------------------------

DESCRIPTION = {"run": "a", "decoder": {"name": "cnn", "kernels": (3, 5)}, "channels": (0, 2)}


def test_a_tuple_in_a_run_description_resumes_meta_training(tmp_path):
    ts = sinusoid_tasks()
    pools, norm = _pools(ts)
    cfg = MAMLConfig(inner_lr=0.05, inner_steps=1, n_way=4, k_shot=1, windows_per_shot=4, eval_windows_per_shot=4,
                     epochs=4, eval_every=2)
    maml = make_maml(cfg, mlp)
    keys = jax.random.PRNGKey(3)[None]
    p0 = jax.vmap(mlp_init)(keys)
    ck = Checkpointer(tmp_path / "ck", every=2)
    train(maml, p0, ts, pools, norm, keys, epochs=2, eval_every=2, checkpointer=ck, description=DESCRIPTION)
    seen = []
    train(maml, p0, ts, pools, norm, keys, epochs=4, eval_every=2, checkpointer=ck, description=DESCRIPTION,
          progress=lambda e, n, r: seen.append(e))
    assert seen == [3, 4], "the same run (its tuples saved as JSON lists) must resume"
    with pytest.raises(ValueError, match="different run"):  # a real difference is still refused
        train(maml, p0, ts, pools, norm, keys, epochs=6, eval_every=2, checkpointer=ck,
              description=DESCRIPTION | {"channels": (0, 1)})
    ck.close()


@dataclasses.dataclass(frozen=True)
class _ConfigWithTuple(MAMLConfig):
    hidden: tuple = (16, 8)


RESULT = {"maml": [0.5], "standalone": [0.7]}


def test_a_tuple_in_a_run_description_resumes_finished_scenarios(tmp_path, monkeypatch):
    runs = []
    monkeypatch.setattr(scenarios, "run_scenario", lambda *a, **k: runs.append(1) or RESULT)
    monkeypatch.setattr(scenarios, "write_outputs", lambda *a, **k: (tmp_path / "table.md").write_text("t\n"))
    monkeypatch.setattr(scenarios.myo_cache, "dataset", lambda *a, **k: SimpleNamespace(tasks=None))
    monkeypatch.setattr(scenarios, "kinematic_channels", lambda ts: None)  # no simulated data to look at
    kw = dict(decoder="bilstm", mc=_ConfigWithTuple(epochs=2, eval_every=1), seeds=1, small=True,
              scenarios=["new_users"], log=lambda s: None)
    scenarios.compare(tmp_path, **kw)
    assert json.loads((tmp_path / "scenarios" / "new_users.json").read_text())["description"]["maml"]["hidden"] \
        == [16, 8]
    again = scenarios.compare(tmp_path, **kw)
    assert runs == [1] and again["new_users"] == RESULT, "the finished scenario is kept, not rerun"
    with pytest.raises(ValueError, match=r"different run \(maml.hidden: \[16, 8\] there, \[16, 4\] here"):
        scenarios.compare(tmp_path, **(kw | {"mc": _ConfigWithTuple(epochs=2, eval_every=1, hidden=(16, 4))}))


# --- --out -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [["personalize", "--epochs", "1"], ["horizon"], ["sweep", "--small"],
                                  ["scenarios", "--small"], ["bci"], ["gait"], ["tune"], ["rl"],
                                  ["simulate", "--no-render"], ["bridge", "--sim"]])
def test_an_out_that_is_an_existing_file_exits_2_before_any_work(argv, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("keep me\n")
    assert main([*argv, "--out", str(tmp_path / "notes.txt")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: the output folder") and "is an existing file" in err and "--out" in err
    assert (tmp_path / "notes.txt").read_text() == "keep me\n"
    assert main([*argv, "--out", str(tmp_path / "notes.txt" / "run")]) == 2
    assert "inside" in capsys.readouterr().err


def test_an_out_in_a_folder_this_user_cannot_write_exits_2(tmp_path, monkeypatch, capsys):
    import os

    from exolab import cli

    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr(cli.os, "access", lambda p, mode: False if str(p) == str(locked) else real(p, mode))
    assert main(["personalize", "--epochs", "1", "--out", str(locked / "run")]) == 2
    assert "cannot be written" in capsys.readouterr().err and not (locked / "run").exists()


def test_a_default_out_that_is_an_existing_file_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "tune_elbow1").write_text("")
    assert main(["tune", "--robot", "elbow1"]) == 2
    assert "runs/tune_elbow1 is an existing file" in capsys.readouterr().err


# --- BCI IV 2a files -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def eeg_head():
    """The first 60 s of a synthetic session with the events of its complete trials."""
    rec = eeg_synth.recording(0, 1, 0)
    n = int(60 * EEG.FS_HZ)
    keep = rec.event_pos < n - 8 * EEG.FS_HZ
    return rec.signals[:n], rec.event_type[keep], rec.event_pos[keep], rec.event_dur[keep]


def test_bci_data_with_mismatched_events_exits_2(eeg_head, tmp_path, capsys):
    s, typ, pos, dur = eeg_head
    write_npz(tmp_path / "A01T.npz", s, typ, pos[:-3], dur)
    with pytest.raises(ValueError, match="columns differ in length"):
        EEG.load_npz(tmp_path / "A01T.npz")
    assert main(["bci", "--data", str(tmp_path), "--subjects", "3", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "error: " in err and "A01T.npz" in err and "export it again" in err


@pytest.mark.parametrize("which", ["first trial", "every event"])
def test_eeg_events_at_position_0_or_below_are_refused(eeg_head, tmp_path, which):
    """The .npz port counts positions from 1: a 0 there (a 0-based export) gave empty or misaligned trials."""
    s, typ, pos, dur = eeg_head
    pos = pos.copy()
    if which == "first trial":
        pos[np.flatnonzero(typ == EEG.EV_TRIAL)[0]] = -1
    else:
        pos -= pos.max() + 1
    write_npz(tmp_path / "A01T.npz", s, typ, pos, dur)  # writes pos + 1: 0 or below
    with pytest.raises(ValueError, match=r"outside the recording's .* counted from 1 \(add 1 to 0-based"):
        EEG.trials(EEG.load_npz(tmp_path / "A01T.npz"))
    with pytest.raises(ValueError, match="outside the recording"):  # a Recording made in code is checked too
        EEG.trials(EEG.Recording(s, typ, pos, dur, 1, 0))


def test_eeg_windows_before_the_recording_and_labels_outside_1_to_4_are_refused(eeg_head, tmp_path):
    s, typ, pos, dur = eeg_head
    first = np.flatnonzero(typ == EEG.EV_TRIAL)[0]
    early = EEG.Recording(s, typ[first:], pos[first:] - pos[first], dur[first:], 1, 0)  # a trial at sample 0
    with pytest.raises(ValueError, match="starts before the recording"):
        EEG.trials(early, window_s=(-0.5, 4.0))
    n = int(np.sum(typ == EEG.EV_TRIAL))
    for bad in (np.r_[np.ones(n - 1), 5.0], np.r_[np.ones(n - 1), np.nan]):
        savemat(tmp_path / "A01E.mat", {"classlabel": bad[:, None]})
        with pytest.raises(ValueError, match="A01E.mat: .*(1..4|not numbers)"):
            EEG.load_labels(tmp_path / "A01E.mat")
    typ_e = np.where(np.isin(typ, EEG.EV_CUES), EEG.EV_UNKNOWN_CUE, typ)
    rec = EEG.Recording(s, typ_e, pos, dur, 1, 1, labels=np.r_[np.ones(n - 1, int), 0])
    with pytest.raises(ValueError, match="class labels must be 1..4"):
        EEG.trials(rec)


# --- gait files ------------------------------------------------------------------------------------------

def _gaitmap_folder(root: pathlib.Path, strides: str, n: int = 400) -> pathlib.Path:
    """gaitmap's example layout: imu_sample.csv (two header rows, 6 channels per foot) and the stride events."""
    folder = root / "gaitmap_feet"
    folder.mkdir(parents=True)
    chans = [(s, f"{k}_{a}") for k in ("acc", "gyr") for a in "xyz" for s in ("left_sensor", "right_sensor")]
    rows = ["sensor," + ",".join(s for s, _ in chans), "axis," + ",".join(a for _, a in chans)]
    rng = np.random.default_rng(0)
    rows += [f"{i}," + ",".join(f"{v:.3f}" for v in rng.normal(size=len(chans))) for i in range(n)]
    (folder / "imu_sample.csv").write_text("\n".join(rows) + "\n")
    (folder / "stride_events_sample.csv").write_text(strides)
    return root


STRIDE_HEADER = "s_id,foot,start,end,ic,tc,min_vel,pre_ic\n"


@pytest.mark.parametrize("strides", [STRIDE_HEADER, ""], ids=["header only", "empty file"])
def test_gait_data_with_an_empty_stride_events_file_exits_2(strides, tmp_path, capsys):
    root = _gaitmap_folder(tmp_path / "data", strides)
    with pytest.raises(ValueError, match="stride_events_sample.csv"):
        gait.load_gaitmap(root / "gaitmap_feet")
    assert main(["gait", "--data", str(root), "--train-walks", "1", "--test-walks", "1", "--walk-s", "20",
                 "--no-stim", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "error: " in err and "stride_events_sample.csv" in err and "gaitmap" in err


def test_gait_heel_strikes_outside_the_recording_are_refused(tmp_path):
    strides = STRIDE_HEADER + "0,left,10,60,50,30,10,5\n1,right,60,900,850,80,60,40\n"
    root = _gaitmap_folder(tmp_path / "data", strides, n=400)
    with pytest.raises(ValueError, match="heel strikes lie outside the recording's 400 samples"):
        gait.load_gaitmap(root / "gaitmap_feet")
    ok = _gaitmap_folder(tmp_path / "ok", STRIDE_HEADER + "0,left,10,60,50,30,10,5\n1,right,60,90,85,80,60,40\n")
    assert gait.load_gaitmap(ok / "gaitmap_feet").heel_strikes.tolist() == [5, 40, 50, 85]


# --- NinaPro DB1 files -----------------------------------------------------------------------------------

def _ninapro_file(path, n=300, emg_channels=10, restimulus=None):
    rng = np.random.default_rng(0)
    movement = np.repeat(np.arange(3), n // 3).astype(float) if restimulus is None else restimulus
    savemat(path, {"emg": rng.random((n, emg_channels)), "glove": rng.random((n, 22)),
                   "restimulus": movement[:, None], "rerepetition": np.ones((n, 1))})
    return path


def test_ninapro_nan_labels_are_refused_not_turned_into_int_min(tmp_path):
    good = ninapro.load_subject(_ninapro_file(tmp_path / "S1_A1_E1.mat"))
    assert good["restimulus"].tolist()[::100] == [0, 1, 2]
    labels = np.repeat(np.arange(3), 100).astype(float)
    labels[150] = np.nan
    with pytest.raises(ValueError, match=r"restimulus labels are not whole numbers 0..12 .*sample 150: nan"):
        ninapro.load_subject(_ninapro_file(tmp_path / "S2_A1_E1.mat", restimulus=labels))
    labels[150] = 13
    with pytest.raises(ValueError, match="0..12"):
        ninapro.load_subject(_ninapro_file(tmp_path / "S3_A1_E1.mat", restimulus=labels))
    with pytest.raises(ValueError, match=r"expected emg \(samples, 10\)"):
        ninapro.load_subject(_ninapro_file(tmp_path / "S4_A1_E1.mat", emg_channels=12))

"""NinaPro DB1 exercise 1 as a TaskSet: subject × movement tasks, repetitions as shots.

Files `S{n}_A1_E1.mat` (scipy.io.loadmat): `emg` (N, 10) at 100 Hz, already
rectified RMS (Otto Bock electrodes); `glove` (N, 22) CyberGlove raw sensor
units; `restimulus` (relabelled movement 0..12, 0 = rest) and `rerepetition`
(1..10). 13 subjects × 12 movements = 156 tasks with 10 shots. The inputs are
the 10 EMG channels; the targets are the glove joints (all 22 by default, or a
subset by index). At 100 Hz a 250 ms window is 25 samples.

Calibration (`calibrate=True`): each subject's glove reading at rest before the
first movement (the recording's opening rest, part of no task) is subtracted from
that subject's targets, as a calibration pose at donning would be: the raw
CyberGlove units differ between subjects by offsets as large as a movement's
range. It uses no repetition of any task, so no query data.
"""

from __future__ import annotations

import pathlib
import re

import numpy as np
import scipy.io

from tasks.taskset import TaskSet, from_streams

FS_HZ = 100.0
N_MOVEMENTS = 12
N_REPETITIONS = 10
N_EMG, N_GLOVE = 10, 22
DEFAULT_DIR = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ninapro_db1_e1"


def subject_files(folder: str | pathlib.Path = DEFAULT_DIR) -> dict[int, pathlib.Path]:
    """subject number -> its .mat file; a clear error if the folder holds none."""
    folder = pathlib.Path(folder)
    files = {int(m.group(1)): p for p in folder.glob("S*_A1_E1.mat") if (m := re.match(r"S(\d+)_A1_E1", p.stem))}
    if not files:
        raise FileNotFoundError(
            f"no NinaPro DB1 files S<n>_A1_E1.mat in {folder}; put the exercise-1 .mat files there "
            "(see shared/data/README.md) or pass the folder that holds them"
        )
    return dict(sorted(files.items()))


def default_test_subjects(subjects: list[int]) -> list[int]:
    """The highest-numbered third of `subjects` (at least one, at least one left to train on)."""
    subjects = sorted(subjects)
    if len(subjects) < 2:
        raise ValueError(f"a subject split needs at least 2 subjects, the folder holds {subjects}")
    n = min(len(subjects) - 1, max(1, round(len(subjects) / 3)))
    return subjects[-n:]


def subject_label(subjects) -> str:
    """'S1–S4, S7–S10' for [1, 2, 3, 4, 7, 8, 9, 10]: consecutive numbers as ranges."""
    runs, out = [], []
    for s in sorted(subjects):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    for a, b in runs:
        out.append(f"S{a}" if a == b else f"S{a}–S{b}" if b > a + 1 else f"S{a}, S{b}")
    return ", ".join(out)


def load_subject(path: str | pathlib.Path) -> dict[str, np.ndarray]:
    """emg (N, 10) float32, glove (N, 22) float32, restimulus (N,), rerepetition (N,) int."""
    d = scipy.io.loadmat(path)
    missing = [k for k in ("emg", "glove", "restimulus", "rerepetition") if k not in d]
    if missing:
        raise ValueError(f"{path} is not a NinaPro DB1 file: keys {missing} missing")
    emg, glove = np.asarray(d["emg"]), np.asarray(d["glove"])
    if emg.ndim != 2 or emg.shape[1] != N_EMG or glove.ndim != 2 or glove.shape[1] != N_GLOVE:
        raise ValueError(f"{path}: expected emg (samples, {N_EMG}) and glove (samples, {N_GLOVE}) as in NinaPro DB1, "
                         f"got emg {emg.shape} and glove {glove.shape}")
    n = emg.shape[0]
    labels = {"restimulus": N_MOVEMENTS, "rerepetition": N_REPETITIONS}
    out = {"emg": emg.astype(np.float32), "glove": glove.astype(np.float32)}
    for k, top in labels.items():
        v = np.asarray(d[k], np.float64).ravel()
        bad = ~np.isfinite(v) | (v != np.round(v)) | (v < 0) | (v > top)
        if v.size != n or glove.shape[0] != n:
            raise ValueError(f"{path}: emg, glove and {k} differ in length ({n}, {glove.shape[0]}, {v.size}); "
                             "one value per sample expected")
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{path}: {int(bad.sum())} of the {n} {k} labels are not whole numbers 0..{top} "
                             f"(the first at sample {i}: {v[i]}); the file is damaged or not a NinaPro DB1 "
                             "exercise-1 file: fix or replace it")
        out[k] = v.astype(np.int32)
    return out


def rest_posture(rec: dict[str, np.ndarray]) -> np.ndarray:
    """(22,) mean glove reading over the opening rest (the samples before the first movement)."""
    moving = np.flatnonzero(rec["restimulus"] > 0)
    first = int(moving[0]) if moving.size else 0
    if first < 10:
        raise ValueError(f"the recording opens with {first} rest samples before the first movement; calibration "
                         "needs at least 10 (0.1 s): pass calibrate=False")
    return rec["glove"][:first].mean(0)


def segments(rec: dict[str, np.ndarray], movement: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The 10 repetitions of `movement` as (emg (L, 10), glove (L, 22)) pairs, in repetition order."""
    out = []
    for rep in range(1, N_REPETITIONS + 1):
        idx = np.flatnonzero((rec["restimulus"] == movement) & (rec["rerepetition"] == rep))
        if idx.size == 0:
            raise ValueError(f"movement {movement} repetition {rep} is missing")
        sl = slice(idx.min(), idx.max() + 1)
        out.append((rec["emg"][sl], rec["glove"][sl]))
    return out


def load_tasks(folder: str | pathlib.Path = DEFAULT_DIR, subjects: list[int] | None = None,
               movements: list[int] | None = None, glove_channels: list[int] | None = None,
               window: int = 25, horizon: int = 10, calibrate: bool = False) -> TaskSet:
    """TaskSet of subject × movement tasks (task name 'S<subject>/M<movement>'), 10 shots each; calibrate:
    targets relative to each subject's rest posture (`rest_posture`)."""
    files = subject_files(folder)
    subjects = list(files) if subjects is None else subjects
    unknown = sorted(set(subjects) - set(files))
    if unknown:
        raise ValueError(f"subjects {unknown} not in {folder}; available: {list(files)}")
    movements = list(range(1, N_MOVEMENTS + 1)) if movements is None else movements
    streams, names = [], []
    for s in subjects:
        rec = load_subject(files[s])
        if calibrate:
            rec["glove"] = rec["glove"] - rest_posture(rec)
        for mv in movements:
            segs = segments(rec, mv)
            if glove_channels is not None:
                segs = [(x, y[:, glove_channels]) for x, y in segs]
            streams.append(segs)
            names.append(f"S{s}/M{mv}")
    return from_streams(streams, window, horizon, task_names=tuple(names))

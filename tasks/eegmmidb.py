"""PhysioNet EEG Motor Movement/Imagery (EEGMMIDB): the motor-IMAGERY runs of any subject folder as `Trials`.

The dataset: 109 subjects, 64 EEG channels (10-10 system) at 160 Hz, µV, EDF+ files `S###R##.edf` (in one
folder, or one sub-folder per subject as PhysioNet ships them). Imagery runs 4, 8, 12: T1 = left fist,
T2 = right fist; runs 6, 10, 14: T1 = both fists, T2 = both feet; T0 = rest (not used); each cue lasts 4.1 s.
15 cues per run, so 45 left/right and 45 fists/feet trials per subject.

Classes are numbered so that the robot's command table (`tasks.bci_drive.COMMANDS`) applies unchanged:
0 left fist → turn left, 1 right fist → turn right, 2 both feet → forward 0.5 m, 3 both fists → stop
(BCI IV 2a's tongue class, which EEGMMIDB lacks).

`load(root, subjects=None, channels="2a", fs=None)` → `Trials` with x (N, C, W) µV from the cue onset +
window_s[0] to + window_s[1], y (N,) 0..3, subject (N,), and `session` holding the run number (4..14) —
the unit the leakage-proof within-subject split (`tasks.eeg_splits.within_subject_by_run`) divides by.
`channels="2a"`: BCI IV 2a's 22 electrodes in its order (`tasks.eeg.EEG_CHANNELS`); `"all"`: the 64.
`fs=250` resamples the continuous run (MNE, before cutting) to BCI IV 2a's rate; with `fs=None` every run is
at 160 Hz: the few recorded at another rate (S088, S092 and S100 at 128 Hz) are resampled to it, so trials of
all subjects have one length and the rate the filters assume.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from tasks.eeg import EEG_CHANNELS, Trials

FS_HZ = 160.0
LINE_HZ = 60.0  # recorded in the USA: the notch belongs at 60 Hz, not 50
CLASSES = ("left_fist", "right_fist", "both_feet", "both_fists")
RUN_CLASSES = {4: (0, 1), 8: (0, 1), 12: (0, 1), 6: (3, 2), 10: (3, 2), 14: (3, 2)}  # run → (T1, T2) class
IMAGERY_RUNS = tuple(sorted(RUN_CLASSES))
WINDOW_S = (0.0, 4.0)  # from the cue onset; the cue lasts 4.1 s
_NAME = re.compile(r"^S(\d{3})R(\d{2})\.edf$", re.IGNORECASE)

DATA_HELP = ("An EEGMMIDB folder holds the EDF+ files S###R##.edf of PhysioNet's EEG Motor Movement/Imagery "
             "database (https://physionet.org/content/eegmmidb/), either side by side or one sub-folder per "
             "subject; the imagery runs R04, R06, R08, R10, R12 and R14 of every subject are needed.")


def files(root) -> dict[tuple[int, int], Path]:
    """{(subject, run): path} of every S###R##.edf under root (searched recursively)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a folder. {DATA_HELP}")
    out = {}
    for p in sorted(root.rglob("*")):
        m = _NAME.match(p.name)
        if m and p.is_file():
            out[int(m[1]), int(m[2])] = p
    return out


def is_eegmmidb(root) -> bool:
    """Whether root holds EEGMMIDB files (S###R##.edf)."""
    return Path(root).is_dir() and bool(files(root))


def subject_ids(root) -> list[int]:
    """The subject numbers that have at least one S###R##.edf under root, sorted."""
    return sorted({s for s, _ in files(root)})


def read_run(path, channels: str = "2a", fs: float | None = None):
    """One EDF+ run as an MNE Raw: channel names standardised ('C3..' → 'C3'), the chosen channels picked
    (in BCI IV 2a's order for '2a'), resampled to fs (None: 160 Hz, the database's rate) where it differs."""
    import mne

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist. {DATA_HELP}")
    raw = mne.io.read_raw_edf(path, preload=True, verbose="error")
    mne.datasets.eegbci.standardize(raw)
    if channels == "2a":
        missing = [c for c in EEG_CHANNELS if c not in raw.ch_names]
        if missing:
            raise ValueError(f"{path}: channels {missing} of BCI IV 2a's 22 are not in the file; pass "
                             "channels='all' to use the file's own channels")
        raw.pick(list(EEG_CHANNELS)).reorder_channels(list(EEG_CHANNELS))
    elif channels != "all":
        raise ValueError(f"channels must be '2a' (BCI IV 2a's 22) or 'all', got {channels!r}")
    fs = FS_HZ if fs is None else float(fs)
    if fs != raw.info["sfreq"]:
        raw.resample(fs, verbose="error")
    return raw


def run_trials(raw, subject: int, run: int, window_s=WINDOW_S) -> Trials:
    """The 15 cues (T1, T2) of one imagery run of `raw`: x (N, C, W) µV from onset + window_s[0] to + [1]."""
    import mne

    where = f"subject {subject} run {run}"
    if run not in RUN_CLASSES:
        raise ValueError(f"{where}: run {run} is not a motor-imagery run; those are {IMAGERY_RUNS}")
    descriptions = set(raw.annotations.description)
    missing = {"T1", "T2"} - descriptions
    if missing:
        raise ValueError(f"{where}: the annotations lack {sorted(missing)} (found {sorted(descriptions) or 'none'});"
                         " EEGMMIDB marks each cue as T1/T2 in the EDF+ annotations — use the file as "
                         "PhysioNet distributes it")
    events, ids = mne.events_from_annotations(raw, event_id={"T1": 1, "T2": 2}, verbose="error")
    fs = float(raw.info["sfreq"])
    a, b = (int(round(w * fs)) for w in window_s)
    if b <= a:
        raise ValueError(f"the window {window_s} s is empty: its end must come after its start")
    data = raw.get_data() * 1e6  # V → µV
    onsets = events[:, 0] - raw.first_samp
    keep = (onsets + a >= 0) & (onsets + b <= data.shape[1])
    if not keep.all():
        raise ValueError(f"{where}: {int((~keep).sum())} cue(s) have a {window_s} s window outside the recording; "
                         f"use a window within the 4.1 s cue")
    x = np.stack([data[:, o + a: o + b] for o in onsets]).astype(np.float32)
    y = np.asarray(RUN_CLASSES[run], np.int32)[events[:, 2] - 1]
    n = len(y)
    return Trials(x, y, np.zeros(n, bool), np.full(n, subject), np.full(n, run))


def load(root, subjects=None, channels: str = "2a", fs: float | None = None, window_s=WINDOW_S,
         runs=IMAGERY_RUNS) -> Trials:
    """The imagery runs of the given subjects (default: every subject under root) as one `Trials`."""
    found = files(root)
    chosen = subject_ids(root) if subjects is None else list(subjects)
    if not chosen:
        raise FileNotFoundError(f"no S###R##.edf files under {root}. {DATA_HELP}")
    missing = [f"S{s:03d}R{r:02d}.edf" for s in chosen for r in runs if (s, r) not in found]
    if missing:
        raise FileNotFoundError(f"{root}: missing {len(missing)} imagery run file(s): {', '.join(missing)}. "
                                f"{DATA_HELP}")
    return Trials.concat([run_trials(read_run(found[s, r], channels, fs), s, r, window_s)
                          for s in chosen for r in runs])


def adjacency(channel_names, sigma_m: float = 0.04) -> np.ndarray:
    """(C, C) Gaussian-kernel electrode graph (zero diagonal) from 10-05 positions (MNE's colin27_1005),
    for ASTGCN."""
    import mne

    pos = mne.channels.make_standard_montage("colin27_1005").get_positions()["ch_pos"]
    p = np.array([pos[c] for c in channel_names])
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    a = np.exp(-(d / sigma_m) ** 2)
    np.fill_diagonal(a, 0.0)
    return a

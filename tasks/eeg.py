"""BCI Competition IV dataset 2a: montage, recordings, loaders and trial segmentation.

The dataset: 9 subjects (A01–A09), 2 sessions on different days (T = training, E = evaluation), 6 runs of 48
trials (12 per class) = 288 trials per session; 22 EEG + 3 EOG channels at 250 Hz; 4 motor-imagery classes
(left hand, right hand, both feet, tongue). A trial: fixation cross and beep at t = 0 (event 768), cue at
t = 2 s (769–772; 783 = "cue unknown" in the E sessions, whose labels ship separately as `A0xE.mat` with
`classlabel`), imagery until t = 6 s. Experts marked artefact trials with event 1023 at the trial's start.

Two distributed forms load into one `Recording` (signals in µV):
- the GDF files `A0xT.gdf` / `A0xE.gdf` (read with MNE's GDF reader);
- the common `.npz` port of them with keys `s` (samples × 25), `etyp`, `epos`, `edur` (events, 1-based
  positions as in the GDF event table) and optionally `artifacts` (one 0/1 flag per trial).

`trials(recording, window)` cuts the trials out: x (N, 22, W) µV, y (N,) in 0..3, and the artefact flags.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

FS_HZ = 250.0
CLASSES = ("left_hand", "right_hand", "feet", "tongue")
EEG_CHANNELS = ("Fz", "FC3", "FC1", "FCz", "FC2", "FC4", "C5", "C3", "C1", "Cz", "C2", "C4", "C6",
                "CP3", "CP1", "CPz", "CP2", "CP4", "P1", "Pz", "P2", "POz")
EOG_CHANNELS = ("EOG-left", "EOG-central", "EOG-right")
N_EEG = len(EEG_CHANNELS)
# (x, y) on the 10–20 grid of the dataset's montage figure, 3.5 cm between neighbours; x to the right ear
_GRID = {"Fz": (0, 2), "FC3": (-2, 1), "FC1": (-1, 1), "FCz": (0, 1), "FC2": (1, 1), "FC4": (2, 1),
         "C5": (-3, 0), "C3": (-2, 0), "C1": (-1, 0), "Cz": (0, 0), "C2": (1, 0), "C4": (2, 0), "C6": (3, 0),
         "CP3": (-2, -1), "CP1": (-1, -1), "CPz": (0, -1), "CP2": (1, -1), "CP4": (2, -1),
         "P1": (-1, -2), "Pz": (0, -2), "P2": (1, -2), "POz": (0, -3)}
POSITIONS_M = np.array([_GRID[c] for c in EEG_CHANNELS], float) * 0.035  # (22, 2)

EV_TRIAL, EV_REJECTED, EV_UNKNOWN_CUE, EV_NEW_RUN = 768, 1023, 783, 32766
EV_CUES = (769, 770, 771, 772)  # left hand, right hand, feet, tongue
WINDOW_FULL_S = (0.0, 6.0)  # the study's 6 s window from the trial start
WINDOW_MI_S = (2.0, 6.0)  # the common motor-imagery window: cue to end of imagery

DATA_HELP = ("Put the BCI Competition IV 2a files (A01T.gdf … A09E.gdf, or their .npz port A01T.npz …, and "
             "the evaluation labels A01E.mat … from the competition's results page) in one folder and pass "
             "it as --data DIR; without --data the job runs on the embedded synthetic generator.")


@dataclasses.dataclass
class Recording:
    """One session: signals (S, 25) µV (22 EEG then 3 EOG), events as 0-based sample positions."""

    signals: np.ndarray
    event_type: np.ndarray  # (E,) int
    event_pos: np.ndarray  # (E,) int, 0-based
    event_dur: np.ndarray  # (E,) int, samples
    subject: int
    session: int  # 0 = T (training), 1 = E (evaluation)
    fs: float = FS_HZ
    labels: np.ndarray | None = None  # (N,) 1..4 for sessions whose cues are 783
    artifacts: np.ndarray | None = None  # (N,) 0/1 from the npz port


def adjacency(sigma_m: float = 0.04) -> np.ndarray:
    """(22, 22) Gaussian-kernel electrode graph (zero diagonal) from the montage's distances."""
    d = np.linalg.norm(POSITIONS_M[:, None] - POSITIONS_M[None], axis=-1)
    a = np.exp(-(d / sigma_m) ** 2)
    np.fill_diagonal(a, 0.0)
    return a


def _check_file(path: Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist. {DATA_HELP}")
    return path


def _subject_session(path: Path) -> tuple[int, int]:
    stem = path.stem.upper()  # A01T
    if len(stem) == 4 and stem[0] == "A" and stem[1:3].isdigit() and stem[3] in "TE":
        return int(stem[1:3]), "TE".index(stem[3])
    return 0, 0


def _check_signals(s: np.ndarray, path: Path) -> np.ndarray:
    s = np.asarray(s)
    if s.ndim != 2 or s.shape[1] != N_EEG + len(EOG_CHANNELS):
        raise ValueError(f"{path}: expected signals of shape (samples, 25) — 22 EEG + 3 EOG — got {s.shape}")
    return s.astype(np.float32)


def _check_events(where, etyp, epos, edur, n_samples: int, first: int = 0) -> None:
    """Refuse an event table whose columns differ in length or whose positions fall outside the signals.
    `first` is the number the source gives the first sample (1 in the .npz port's `epos`)."""
    if not len(etyp) == len(epos) == len(edur):
        raise ValueError(f"{where}: the event table's columns differ in length ({len(etyp)} types, {len(epos)} "
                         f"positions, {len(edur)} durations); the file is damaged or was cut wrongly: export "
                         "it again with one type, position and duration per event")
    bad = np.flatnonzero((epos < 0) | (epos >= n_samples))
    if bad.size:
        i = bad[0]
        raise ValueError(f"{where}: {bad.size} of {len(epos)} event positions lie outside the recording's "
                         f"{n_samples} samples numbered from {first} (the first: event {i}, type {etyp[i]}, at "
                         f"{epos[i] + first}); the positions must be sample numbers of this recording"
                         + (" counted from 1 (add 1 to 0-based ones)" if first == 1 else ""))


def _check_labels(where, labels: np.ndarray) -> np.ndarray:
    bad = ~np.isin(labels, (1, 2, 3, 4))
    if bad.any():
        raise ValueError(f"{where}: class labels must be 1..4 (left hand, right hand, feet, tongue); "
                         f"{int(bad.sum())} of {labels.size} are not (e.g. {labels[bad][0]})")
    return labels


def load_labels(path) -> np.ndarray:
    """The evaluation session's true labels (N,) in 1..4 from `A0xE.mat` (key `classlabel`)."""
    from scipy.io import loadmat

    path = _check_file(path)
    m = loadmat(path)
    if "classlabel" not in m:
        raise ValueError(f"{path}: no key 'classlabel'; expected the BCI IV 2a evaluation labels A0xE.mat")
    raw = np.asarray(m["classlabel"], float).ravel()
    if not np.isfinite(raw).all():
        raise ValueError(f"{path}: {int((~np.isfinite(raw)).sum())} of the class labels are not numbers; "
                         "expected one label 1..4 per trial")
    return _check_labels(path, raw.astype(int))


def load_npz(path, labels=None) -> Recording:
    """The `.npz` port: `s` (S, 25) µV, `etyp`, `epos` (1-based), `edur`, optional `artifacts`."""
    path = _check_file(path)
    with np.load(path) as z:
        missing = {"s", "etyp", "epos", "edur"} - set(z.files)
        if missing:
            raise ValueError(f"{path}: not a BCI IV 2a .npz port, missing keys {sorted(missing)}")
        rec = Recording(
            signals=_check_signals(z["s"], path), event_type=z["etyp"].ravel().astype(int),
            event_pos=z["epos"].ravel().astype(int) - 1, event_dur=z["edur"].ravel().astype(int),
            subject=_subject_session(path)[0], session=_subject_session(path)[1],
            artifacts=z["artifacts"].ravel().astype(int) if "artifacts" in z.files else None,
        )
    _check_events(path, rec.event_type, rec.event_pos, rec.event_dur, rec.signals.shape[0], first=1)
    rec.labels = None if labels is None else np.asarray(labels).ravel().astype(int)
    return rec


def load_gdf(path, labels=None) -> Recording:
    """A `A0xT.gdf` / `A0xE.gdf` file (MNE's GDF reader); signals converted to µV."""
    import mne

    path = _check_file(path)
    raw = mne.io.read_raw_gdf(path, preload=True, verbose="error")
    fs = float(raw.info["sfreq"])
    ann = raw.annotations
    rec = Recording(
        signals=_check_signals(raw.get_data().T * 1e6, path),
        event_type=np.array([int(float(d)) for d in ann.description], int),
        event_pos=np.round(np.asarray(ann.onset) * fs).astype(int),
        event_dur=np.round(np.asarray(ann.duration) * fs).astype(int),
        subject=_subject_session(path)[0], session=_subject_session(path)[1], fs=fs,
        labels=None if labels is None else np.asarray(labels).ravel().astype(int),
    )
    _check_events(path, rec.event_type, rec.event_pos, rec.event_dur, rec.signals.shape[0])
    return rec


def load_bciiv2a(root, subject: int, session: int) -> Recording:
    """Subject 1..9, session 0 (T) or 1 (E) from a folder of .gdf or .npz files (+ A0xE.mat labels)."""
    root = Path(root)
    stem = f"A{subject:02d}{'TE'[session]}"
    label_file = root / f"{stem}.mat"
    labels = load_labels(label_file) if label_file.is_file() else None
    for ext, loader in ((".npz", load_npz), (".gdf", load_gdf)):
        if (root / f"{stem}{ext}").is_file():
            return loader(root / f"{stem}{ext}", labels=labels)
    raise FileNotFoundError(f"neither {stem}.gdf nor {stem}.npz in {root}. {DATA_HELP}")


@dataclasses.dataclass
class Trials:
    """x (N, C, W) µV, y (N,) class 0..3, rejected (N,) bool (expert artefact marks), subject/session (N,);
    session is 0/1 (T/E) for BCI IV 2a and the run number (4..14) for EEGMMIDB (`tasks.eegmmidb`)."""

    x: np.ndarray
    y: np.ndarray
    rejected: np.ndarray
    subject: np.ndarray
    session: np.ndarray

    def __len__(self) -> int:
        return len(self.y)

    def select(self, mask) -> Trials:
        return Trials(*(a[mask] for a in dataclasses.astuple(self)))

    @staticmethod
    def concat(parts) -> Trials:
        return Trials(*(np.concatenate(a) for a in zip(*(dataclasses.astuple(p) for p in parts), strict=True)))


def _fill_nan(s: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaN samples (the real files mark amplifier saturation with NaN)."""
    if not np.isnan(s).any():
        return s
    s = s.copy()
    t = np.arange(s.shape[0])
    for c in range(s.shape[1]):
        bad = np.isnan(s[:, c])
        if bad.all():
            s[:, c] = 0.0
        elif bad.any():
            s[bad, c] = np.interp(t[bad], t[~bad], s[~bad, c])
    return s


def trials(rec: Recording, window_s=WINDOW_FULL_S, exclude_rejected: bool = False) -> Trials:
    """Cut every trial (event 768) into x (N, 22, W) µV from trial start + window_s[0] to + window_s[1]."""
    et, ep = rec.event_type, rec.event_pos
    where = f"subject {rec.subject} session {rec.session}"
    _check_events(where, et, ep, rec.event_dur, rec.signals.shape[0])
    starts = ep[et == EV_TRIAL]
    if starts.size == 0:
        raise ValueError(f"subject {rec.subject} session {rec.session}: no trial-start events ({EV_TRIAL})")
    cue_mask = np.isin(et, (*EV_CUES, EV_UNKNOWN_CUE))
    cue_pos, cue_type = ep[cue_mask], et[cue_mask]
    # each trial's cue is the first cue event after its start
    idx = np.searchsorted(cue_pos, starts, side="left")
    if (idx >= cue_pos.size).any():
        raise ValueError(f"subject {rec.subject} session {rec.session}: a trial has no cue event")
    cue = cue_type[idx]
    if (cue == EV_UNKNOWN_CUE).any():
        if rec.labels is None:
            raise ValueError(f"subject {rec.subject} session {rec.session}: cues are 'unknown' (783); pass the "
                             "true labels (A0xE.mat, key classlabel) to the loader")
        if rec.labels.size != starts.size:
            raise ValueError(f"{where}: {rec.labels.size} labels for {starts.size} trials; pass the label file "
                             "of this session (A0xE.mat)")
        y = _check_labels(where, rec.labels) - 1
    else:
        y = np.searchsorted(EV_CUES, cue)
    rejected = np.isin(starts, ep[et == EV_REJECTED])
    if rec.artifacts is not None and rec.artifacts.size == starts.size:
        rejected |= rec.artifacts.astype(bool)
    a, b = (int(round(w * rec.fs)) for w in window_s)
    if b <= a:
        raise ValueError(f"the window {window_s} s is empty: its end must come after its start")
    if (starts + a < 0).any():
        raise ValueError(f"{where}: a {window_s} s window starts before the recording does (a trial starts at "
                         f"sample {starts.min()}); use a window that starts at or after the trial start")
    if (starts + b > rec.signals.shape[0]).any():
        raise ValueError(f"a {window_s} s window runs past the end of the recording")
    eeg = _fill_nan(rec.signals[:, :N_EEG])
    x = np.stack([eeg[s + a: s + b].T for s in starts]).astype(np.float32)
    n = len(starts)
    out = Trials(x, y.astype(np.int32), rejected, np.full(n, rec.subject), np.full(n, rec.session))
    return out.select(~rejected) if exclude_rejected else out

"""Gait recordings for the wearable stimulator: loaders, the device's 8 features, labels and windows.

A `GaitRecording` holds acceleration (T, S, 3) in m/s² from S sensors (2 = left and right leg, the device;
1 = lower back), the sampling rate, and the reference heel strikes (sample indices and side, 0 = left,
1 = right). Labels follow the thesis's two-class scheme: node 1 (left leg) stimulates while the left leg
swings, which starts at the right heel strike; node 2 (right leg) from the left heel strike. So
    class 0 (node 1) after a right heel strike, class 1 (node 2) after a left heel strike,
and -1 (no label) outside the walking bouts (before a bout's first heel strike and after its last).

- `load_gaitmap(folder)`: gaitmap's example (`imu_sample.csv`, `stride_events_sample.csv`): a foot-worn IMU
  on each foot at 204.8 Hz, heel strikes = the strides' `ic` and `pre_ic` (motion-capture derived).
- `load_mobgap(folder)`: mobgap's lab example (`HA/<subject>/data.mat`): lower-back IMU at 100 Hz (acc in g,
  converted to m/s²), heel strikes from the INDIP reference's `InitialContact_Event` / `_LeftRight`, one
  recording per trial with a reference, bouts = the reference's micro walking bouts.
- `features(acc)`: the device's input — the 3 axes of every sensor side by side, then each sensor's
  magnitude (2 legs → 8 features; 1 sensor → 4). `Rescaler` maps them to [-1, 1] with training min/max.
- `windows(x, labels, window)`: causal windows ending at each labelled sample, labelled by that sample.
"""

from __future__ import annotations

import dataclasses
import fractions
import pathlib

import numpy as np

G = 9.80665
DATA_HELP = ("expected the public example data in ../shared/data (gaitmap_feet/: imu_sample.csv and "
             "stride_events_sample.csv from mad-lab-fau/gaitmap example_data; mobgap_lab/: HA/001/data.mat … "
             "from mobilise-d/mobgap example_data/data/lab)")


@dataclasses.dataclass(frozen=True)
class GaitRecording:
    name: str
    subject: str
    fs: float
    acc: np.ndarray  # (T, S, 3) m/s²
    sensors: tuple[str, ...]
    heel_strikes: np.ndarray  # (E,) int sample indices, increasing
    sides: np.ndarray  # (E,) int, 0 = left, 1 = right
    bouts: np.ndarray  # (B, 2) int [first, last] heel-strike sample of each walking bout

    def __post_init__(self):
        if self.acc.ndim != 3 or self.acc.shape[2] != 3 or self.acc.shape[1] != len(self.sensors):
            raise ValueError(f"acc must be (T, {len(self.sensors)} sensors, 3), got {self.acc.shape}")
        if self.heel_strikes.shape != self.sides.shape:
            raise ValueError("heel_strikes and sides must have the same length")
        if np.any(np.diff(self.heel_strikes) < 0):
            raise ValueError("heel strikes must be sorted in time")
        outside = (self.heel_strikes < 0) | (self.heel_strikes >= self.acc.shape[0])
        if outside.any():
            raise ValueError(f"{self.name}: {int(outside.sum())} heel strikes lie outside the recording's "
                             f"{self.acc.shape[0]} samples (e.g. at {self.heel_strikes[outside][0]}); the events "
                             "must be sample indices of this recording")

    @property
    def n_samples(self) -> int:
        return self.acc.shape[0]


def labels(rec: GaitRecording) -> np.ndarray:
    """(T,) int: 0 after a right heel strike, 1 after a left one, -1 outside the bouts."""
    y = np.full(rec.n_samples, -1, np.int32)
    hs, side = rec.heel_strikes, rec.sides
    for first, last in rec.bouts:
        inside = (hs >= first) & (hs <= last)
        for h, nxt, s in zip(hs[inside], [*hs[inside][1:], last + 1], side[inside], strict=True):
            y[h:min(nxt, rec.n_samples)] = 1 - s
    return y


def features(acc: np.ndarray) -> np.ndarray:
    """(T, S, 3) → (T, 4S) float32: the S sensors' 3 axes side by side, then the S magnitudes."""
    acc = np.asarray(acc, np.float64)
    axes = acc.reshape(acc.shape[0], -1)
    return np.concatenate([axes, np.linalg.norm(acc, axis=2)], axis=1).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Rescaler:
    """Per-feature min/max from training data → [-1, 1] (values beyond the training range go past ±1)."""
    lo: np.ndarray
    hi: np.ndarray

    @staticmethod
    def fit(x: np.ndarray) -> Rescaler:
        flat = np.asarray(x).reshape(-1, np.asarray(x).shape[-1])
        return Rescaler(flat.min(0), flat.max(0))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        span = np.where(self.hi > self.lo, self.hi - self.lo, 1.0)
        return (2.0 * (np.asarray(x) - self.lo) / span - 1.0).astype(np.float32)


def windows(x: np.ndarray, y: np.ndarray, window: int = 40, hop: int = 1) -> tuple[np.ndarray, np.ndarray,
                                                                                   np.ndarray]:
    """x (T, F), y (T,) → (N, window, F) windows ending at each labelled sample t ≥ window − 1 (every `hop`-th),
    their labels (N,) and end indices (N,)."""
    if x.shape[0] < window:
        raise ValueError(f"a recording of {x.shape[0]} samples is shorter than the {window}-sample window")
    ends = np.arange(window - 1, x.shape[0], hop)
    ends = ends[y[ends] >= 0]
    view = np.lib.stride_tricks.sliding_window_view(x, window, axis=0)  # (T-w+1, F, w)
    return np.ascontiguousarray(view[ends - window + 1].transpose(0, 2, 1)), y[ends], ends


def resample(rec: GaitRecording, fs: float) -> GaitRecording:
    """Polyphase resampling (scipy.signal.resample_poly) to `fs`; event indices scaled and rounded."""
    from scipy import signal

    if abs(rec.fs - fs) < 1e-9:
        return rec
    ratio = fractions.Fraction(fs / rec.fs).limit_denominator(1000)
    acc = signal.resample_poly(rec.acc, ratio.numerator, ratio.denominator, axis=0)
    scale = lambda i: np.minimum(np.round(np.asarray(i) * fs / rec.fs).astype(np.int64), acc.shape[0] - 1)  # noqa: E731
    return dataclasses.replace(rec, fs=float(fs), acc=acc, heel_strikes=scale(rec.heel_strikes),
                               bouts=scale(rec.bouts).reshape(-1, 2))


def split_bouts(rec: GaitRecording) -> list[GaitRecording]:
    """One recording per walking bout (samples from the bout's first to its last heel strike + 1 s)."""
    out = []
    for i, (first, last) in enumerate(rec.bouts):
        end = min(rec.n_samples, last + int(rec.fs))
        keep = (rec.heel_strikes >= first) & (rec.heel_strikes <= last)
        out.append(dataclasses.replace(rec, name=f"{rec.name}/bout{i + 1}", acc=rec.acc[first:end],
                                       heel_strikes=rec.heel_strikes[keep] - first, sides=rec.sides[keep],
                                       bouts=np.array([[0, last - first]])))
    return out


def _require(path: pathlib.Path) -> pathlib.Path:
    if not path.exists():
        raise FileNotFoundError(f"{path} not found; {DATA_HELP}")
    return path


def load_gaitmap(folder) -> GaitRecording:
    """gaitmap's two-foot example walk: (T, 2, 3) acc at 204.8 Hz, heel strikes of both feet.

    Bouts: the gait is split where consecutive heel strikes are more than 1 s apart (in the example, once: at
    the turn of the 2 × 20 m walk, where the reference has a missing step)."""
    folder = pathlib.Path(folder)
    imu_path, ev_path = _require(folder / "imu_sample.csv"), _require(folder / "stride_events_sample.csv")
    with open(imu_path) as f:
        sensors = f.readline().strip().split(",")[1:]
        axes = f.readline().strip().split(",")[1:]
    col = {(s, a): i + 1 for i, (s, a) in enumerate(zip(sensors, axes, strict=False))}
    missing = [f"{s}/acc_{a}" for s in ("left_sensor", "right_sensor") for a in "xyz" if (s, f"acc_{a}") not in col]
    if missing or len(sensors) != len(axes):
        raise ValueError(f"{imu_path}: expected gaitmap's two header rows (sensor, axis) of equal length naming "
                         f"acc_x/y/z of left_sensor and right_sensor; missing: {', '.join(missing) or 'none'}; "
                         f"{DATA_HELP}")
    imu = np.loadtxt(imu_path, delimiter=",", skiprows=2, ndmin=2)
    if imu.shape[0] == 0 or imu.shape[1] != len(sensors) + 1:
        raise ValueError(f"{imu_path}: {imu.shape[0]} samples of {imu.shape[1]} columns; expected samples with "
                         f"the {len(sensors) + 1} columns its header names")
    acc = np.stack([np.stack([imu[:, col[(s, f"acc_{a}")]] for a in "xyz"], axis=1)
                    for s in ("left_sensor", "right_sensor")], axis=1)
    with open(ev_path) as f:
        header = f.readline().strip().split(",")
    need = {"foot", "ic", "pre_ic"} - set(header)
    if need:
        raise ValueError(f"{ev_path}: no column(s) {sorted(need)} in its header {header}; expected gaitmap's "
                         f"stride events (s_id, foot, start, end, ic, tc, min_vel, pre_ic); {DATA_HELP}")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an empty table warns here and is refused below
        ev = np.atleast_1d(np.genfromtxt(ev_path, delimiter=",", names=True, dtype=None, encoding="utf-8"))
    if ev.size == 0:
        raise ValueError(f"{ev_path} holds no strides (only its header); the gait job needs the reference heel "
                         f"strikes: {DATA_HELP}")
    hs, sides = [], []
    for side, foot in enumerate(("left", "right")):
        mine = ev[ev["foot"] == foot]
        times = np.unique(np.concatenate([mine["ic"], mine["pre_ic"]]))
        times = times[np.isfinite(times)].astype(np.int64)
        hs.append(times)
        sides.append(np.full(times.shape, side))
    hs, sides = np.concatenate(hs), np.concatenate(sides)
    if hs.size < 2:
        raise ValueError(f"{ev_path}: {hs.size} heel strikes (ic/pre_ic of feet 'left' and 'right'); a walk needs "
                         "at least two")
    order = np.argsort(hs, kind="stable")
    hs, sides = hs[order], sides[order]
    return GaitRecording("gaitmap", "gaitmap", 204.8, acc, ("left_foot", "right_foot"), hs, sides,
                         _bouts_from_gaps(hs, 1.0 * 204.8))


def _bouts_from_gaps(hs: np.ndarray, max_gap: float) -> np.ndarray:
    cuts = np.flatnonzero(np.diff(hs) > max_gap)
    starts, ends = np.r_[0, cuts + 1], np.r_[cuts, len(hs) - 1]
    return np.stack([hs[starts], hs[ends]], axis=1)


def load_mobgap(folder, subject: str) -> list[GaitRecording]:
    """mobgap's lab example for one subject (e.g. "001"): one recording per trial that has INDIP reference
    heel strikes; acc (T, 1, 3) in m/s² at 100 Hz."""
    from scipy import io

    path = _require(pathlib.Path(folder) / "HA" / subject / "data.mat")
    data = io.loadmat(path, struct_as_record=False, squeeze_me=True)["data"]
    out = []
    for tm_name in data._fieldnames:
        tm = getattr(data, tm_name)
        for test_name in tm._fieldnames:
            test = getattr(tm, test_name)
            for trial_name in test._fieldnames:
                trial = getattr(test, trial_name)
                lb = trial.SU.LowerBack
                fs = float(lb.Fs.Acc)
                wbs = np.atleast_1d(getattr(trial.Standards.INDIP, "MicroWB", np.array([])))
                hs, sides, bouts = [], [], []
                for wb in wbs:
                    ic = np.atleast_1d(wb.InitialContact_Event).astype(float)
                    lr = np.atleast_1d(wb.InitialContact_LeftRight)
                    ok = np.isfinite(ic)
                    if ok.sum() < 2:
                        continue
                    idx = np.round(ic[ok] * fs).astype(np.int64) - 1  # seconds from the first sample (at 1/fs)
                    hs.append(idx)
                    sides.append(np.array([0 if str(s).lower().startswith("l") else 1 for s in lr[ok]]))
                    bouts.append([idx.min(), idx.max()])
                if not hs:
                    continue
                hs, sides = np.concatenate(hs), np.concatenate(sides)
                order = np.argsort(hs, kind="stable")
                acc = np.asarray(lb.Acc, np.float64)[:, None, :] * G
                out.append(GaitRecording(f"mobgap/{subject}/{test_name}/{trial_name}", subject, fs, acc,
                                         ("lower_back",), hs[order], sides[order], np.array(bouts)))
    if not out:
        raise ValueError(f"{path} has no trial with INDIP reference initial contacts")
    return out

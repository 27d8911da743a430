"""Evaluation protocols over pooled `Trials`, as index arrays; nothing here looks at signal values.

- `within_subject`: per subject, train and validate on session T (a stratified 80/20 split), test on
  session E — the competition's protocol.
- `within_subject_by_run`: per subject, train and validate on the earlier runs (a stratified 80/20 split),
  test on the later runs (EEGMMIDB: runs 12 and 14; `Trials.session` holds the run number). Nothing of a
  test run is in training, validation or the normalisation statistics (those come from training trials).
- `leave_one_subject_out`: per test subject s, test on all of s's trials; validate on one other subject
  (the next in order), train on the remaining subjects. The test subject is in neither training nor
  validation data, so model selection never sees it.
- `five_fold`: per subject, 5-fold stratified cross-validation over the trials of a session (MOABB's
  within-session evaluation; trials of one run fall on both sides), validation 20 % of each training part.

The study's own protocols, kept to show how much they inflate (their test trials are the validation trials,
so `check_no_leakage` refuses them; `STUDY_PROTOCOLS` marks them):
- `study_within`: per subject, a stratified 80/20 trial split over all its trials; the study reports the
  best subject's validation accuracy.
- `study_pooled`: the trials of all subjects but one pooled with a stratified 80/20 split (the 20 % are the
  validation and the reported trials), and a second fold testing the same training on the held-out subject.

`stack(folds)` pads the folds to common sizes for `vmap`: each index array is filled up with repeats of its
own entries and a mask marks the real ones, so a padded batch never touches another split's trials.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tasks.eeg import Trials


@dataclasses.dataclass(frozen=True)
class Fold:
    name: str
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray


def _stratified_split(rng, idx, y, val_frac):
    val = []
    for c in np.unique(y[idx]):
        members = rng.permutation(idx[y[idx] == c])
        val.append(members[: int(round(val_frac * members.size))])
    val = np.sort(np.concatenate(val))
    return np.setdiff1d(idx, val), val


def within_subject(t: Trials, val_frac: float = 0.2, seed: int = 0) -> list[Fold]:
    rng = np.random.default_rng(seed)
    folds = []
    for s in np.unique(t.subject):
        train_pool = np.flatnonzero((t.subject == s) & (t.session == 0))
        test = np.flatnonzero((t.subject == s) & (t.session == 1))
        if train_pool.size == 0 or test.size == 0:
            raise ValueError(f"subject {s}: within-subject evaluation needs both sessions (T and E)")
        train, val = _stratified_split(rng, train_pool, t.y, val_frac)
        folds.append(Fold(f"S{s}", train, val, test))
    return folds


def within_subject_by_run(t: Trials, test_runs=(12, 14), val_frac: float = 0.2, seed: int = 0) -> list[Fold]:
    rng = np.random.default_rng(seed)
    folds = []
    for s in np.unique(t.subject):
        mine = t.subject == s
        train_pool = np.flatnonzero(mine & ~np.isin(t.session, test_runs))
        test = np.flatnonzero(mine & np.isin(t.session, test_runs))
        if train_pool.size == 0 or test.size == 0:
            raise ValueError(f"subject {s}: the split by run needs trials of the test runs {test_runs} and of "
                             f"earlier runs; found runs {sorted(set(t.session[mine].tolist()))}")
        train, val = _stratified_split(rng, train_pool, t.y, val_frac)
        folds.append(Fold(f"S{s}", train, val, test))
    return folds


def five_fold(t: Trials, k: int = 5, val_frac: float = 0.2, seed: int = 0) -> list[Fold]:
    from sklearn.model_selection import StratifiedKFold

    rng = np.random.default_rng(seed)
    folds = []
    for s in np.unique(t.subject):
        idx = np.flatnonzero(t.subject == s)
        cv = StratifiedKFold(k, shuffle=True, random_state=seed)
        for i, (tr, te) in enumerate(cv.split(idx, t.y[idx])):
            train, val = _stratified_split(rng, idx[tr], t.y, val_frac)
            folds.append(Fold(f"S{s} k{i}", train, val, idx[te]))
    return folds


def study_within(t: Trials, val_frac: float = 0.2, seed: int = 0) -> list[Fold]:
    rng = np.random.default_rng(seed)
    folds = []
    for s in np.unique(t.subject):
        train, val = _stratified_split(rng, np.flatnonzero(t.subject == s), t.y, val_frac)
        folds.append(Fold(f"S{s}", train, val, val))
    return folds


def study_pooled(t: Trials, held_out: int | None = None, val_frac: float = 0.2, seed: int = 0) -> list[Fold]:
    """Folds 'pooled 80/20' (test = the pooled validation trials) and 'held-out S<n>' (default: the last
    subject), trained on the same trials."""
    subjects = np.unique(t.subject)
    held_out = int(subjects[-1]) if held_out is None else held_out
    if held_out not in subjects or subjects.size < 2:
        raise ValueError(f"the pooled protocol needs ≥ 2 subjects and a held-out one among them; got subjects "
                         f"{subjects.tolist()}, held out {held_out}")
    rng = np.random.default_rng(seed)
    train, val = _stratified_split(rng, np.flatnonzero(t.subject != held_out), t.y, val_frac)
    return [Fold("pooled 80/20", train, val, val), Fold(f"held-out S{held_out}", train, val,
                                                          np.flatnonzero(t.subject == held_out))]


STUDY_PROTOCOLS = ("study_within", "study_pooled")


def leave_one_subject_out(t: Trials) -> list[Fold]:
    subjects = np.unique(t.subject)
    if subjects.size < 3:
        raise ValueError(f"leave-one-subject-out needs ≥ 3 subjects (train, validation, test), got {subjects.size}; "
                         "with fewer, choose the within-subject protocols (--protocols within,cv5,study_within)")
    folds = []
    for i, s in enumerate(subjects):
        v = subjects[(i + 1) % subjects.size]
        folds.append(Fold(f"S{s}", np.flatnonzero((t.subject != s) & (t.subject != v)),
                          np.flatnonzero(t.subject == v), np.flatnonzero(t.subject == s)))
    return folds


def check_no_leakage(t: Trials, folds: list[Fold], cross_subject: bool, by_run: bool = False) -> None:
    """Raise if a fold shares a trial (cross-subject: a subject; by run: a subject's run) between
    training/validation and test."""
    for f in folds:
        for a, b, what in ((f.train, f.test, "train/test"), (f.val, f.test, "validation/test"),
                           (f.train, f.val, "train/validation")):
            if np.intersect1d(a, b).size:
                raise AssertionError(f"fold {f.name}: {what} share trials")
        if cross_subject and np.isin(t.subject[f.test], t.subject[np.concatenate([f.train, f.val])]).any():
            raise AssertionError(f"fold {f.name}: the test subject is in the training or validation data")
        if by_run:
            fit = np.concatenate([f.train, f.val])
            shared = set(zip(t.subject[f.test].tolist(), t.session[f.test].tolist(), strict=True)) & set(
                zip(t.subject[fit].tolist(), t.session[fit].tolist(), strict=True))
            if shared:
                raise AssertionError(f"fold {f.name}: test run(s) {sorted(shared)} (subject, run) are in the "
                                     "training or validation data")


def _pad(idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    reps = np.resize(idx, n)
    mask = np.arange(n) < idx.size
    return reps, mask


def stack(folds: list[Fold], batch: int) -> dict[str, np.ndarray]:
    """Index arrays (F, n_split) and masks; training padded to a whole number of batches."""
    out = {}
    for split in ("train", "val", "test"):
        arrays = [getattr(f, split) for f in folds]
        n = max(a.size for a in arrays)
        if split == "train":
            if n < batch:
                raise ValueError(f"a fold has {n} training trials, fewer than the batch size {batch}")
            n = -(-n // batch) * batch
        padded = [_pad(a, n) for a in arrays]
        out[split] = np.stack([p[0] for p in padded])
        out[f"{split}_mask"] = np.stack([p[1] for p in padded])
    return out

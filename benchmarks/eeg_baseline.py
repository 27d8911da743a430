"""How hard the EEG data is for a linear classifier: log band power (8–30 Hz, 2–6 s, per channel) + a
least-squares linear discriminant, within-subject (train session T, test E) and leave-one-subject-out.

    python benchmarks/eeg_baseline.py                 # the synthetic default, 9 subjects
    python benchmarks/eeg_baseline.py --data DIR      # BCI IV 2a files
"""

from __future__ import annotations

import argparse

import numpy as np

from tasks import eeg as EEG
from tasks import eeg_preprocess as PP
from tasks import eeg_synth


def _features(t: EEG.Trials) -> np.ndarray:
    return np.log(PP.filter_trials(t.x, band=(8.0, 30.0), notch=None).var(-1))


def _lda_accuracy(f_tr, y_tr, f_te, y_te) -> float:
    m, s = f_tr.mean(0), f_tr.std(0)
    a = np.c_[(f_tr - m) / s, np.ones(len(f_tr))]
    w = np.linalg.lstsq(a, np.eye(4)[y_tr], rcond=None)[0]
    return float(np.mean(np.argmax(np.c_[(f_te - m) / s, np.ones(len(f_te))] @ w, 1) == y_te))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data")
    p.add_argument("--subjects", type=int, default=9)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    subjects = range(1, a.subjects + 1)
    t = {(s, ss): EEG.trials(EEG.load_bciiv2a(a.data, s, ss) if a.data else eeg_synth.recording(a.seed, s, ss),
                             EEG.WINDOW_MI_S, exclude_rejected=True) for s in subjects for ss in (0, 1)}
    f = {k: _features(v) for k, v in t.items()}
    within = [_lda_accuracy(f[s, 0], t[s, 0].y, f[s, 1], t[s, 1].y) for s in subjects]
    cross = []
    for s in subjects:
        others = [k for k in t if k[0] != s]
        cross.append(_lda_accuracy(np.concatenate([f[k] for k in others]), np.concatenate([t[k].y for k in others]),
                                   np.concatenate([f[s, 0], f[s, 1]]), np.concatenate([t[s, 0].y, t[s, 1].y])))
    print("| subject | " + " | ".join(str(s) for s in subjects) + " | mean |")
    print("|---" * (len(within) + 2) + "|")
    for name, acc in (("within (T→E)", within), ("leave-one-subject-out", cross)):
        print(f"| {name} | " + " | ".join(f"{100 * x:.0f}" for x in acc) + f" | {100 * np.mean(acc):.1f} |")


if __name__ == "__main__":
    main()

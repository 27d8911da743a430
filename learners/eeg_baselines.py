"""The field's motor-imagery baselines as scikit-learn pipelines, and a permutation test for chance level.

- `csp_lda`: common spatial patterns (`mne.decoding.CSP`, 8 components, log-variance, Ledoit-Wolf
  regularised per-trial covariances averaged per class) + linear discriminant analysis.
- `ts_lr`: per-trial covariances (`pyriemann` OAS estimator) mapped to the Riemannian tangent space at the
  training trials' mean + logistic regression.

Both take band-passed trials x (N, C, W) (the field uses 8–32 Hz) and are fitted on training trials only.
`evaluate(name, x, y, splits)` → predictions per split; `permutation_null(...)` refits on training labels
shuffled within groups (e.g. within each run, so the null keeps which classes a run holds) and returns the
null distribution of the mean test accuracy over the splits.
"""

from __future__ import annotations

import numpy as np

NAMES = ("csp_lda", "ts_lr")
LABELS = {"csp_lda": "CSP + LDA", "ts_lr": "TS + LR"}


def make_pipeline(name: str):
    """An unfitted scikit-learn pipeline for x (N, C, W)."""
    from mne.decoding import CSP
    from pyriemann.estimation import Covariances
    from pyriemann.tangentspace import TangentSpace
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline as pipe

    if name == "csp_lda":
        return pipe(CSP(n_components=8, reg="ledoit_wolf", log=True, rank="full", cov_est="epoch"),
                    LinearDiscriminantAnalysis())
    if name == "ts_lr":
        return pipe(Covariances("oas"), TangentSpace(metric="riemann"), LogisticRegression(C=1.0, max_iter=1000))
    raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(NAMES)}")


def evaluate(name: str, x: np.ndarray, y: np.ndarray, splits) -> list[np.ndarray]:
    """splits: [(train (n,), test (m,)) index arrays] → predicted classes (m,) per split."""
    import mne

    with mne.utils.use_log_level("error"):
        return [make_pipeline(name).fit(x[tr], y[tr]).predict(x[te]) for tr, te in splits]


def _shuffle_within(y: np.ndarray, groups: np.ndarray, rng) -> np.ndarray:
    y = y.copy()
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        y[idx] = rng.permutation(y[idx])
    return y


def permutation_null(name: str, x, y, splits, groups, n_perm: int = 100, seed: int = 0) -> np.ndarray:
    """(n_perm,) mean test accuracy over the splits of `name` fitted on training labels shuffled within
    `groups` (N,); scored against the true test labels."""
    rng = np.random.default_rng(seed)
    null = np.empty(n_perm)
    for i in range(n_perm):
        y_perm = _shuffle_within(y, groups, rng)
        preds = evaluate(name, x, y_perm, splits)
        null[i] = np.mean([np.mean(p == y[te]) for p, (_, te) in zip(preds, splits, strict=True)])
    return null


def permutation_p(observed: float, null: np.ndarray) -> float:
    """One-sided p = (1 + #{null ≥ observed}) / (1 + n_perm)."""
    return float((1 + np.sum(null >= observed)) / (1 + null.size))

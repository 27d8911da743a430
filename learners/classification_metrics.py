"""Classification metrics (numpy): accuracy, macro F1, Cohen's kappa, confusion matrix, McNemar's test."""

from __future__ import annotations

import numpy as np


def confusion(y_true, y_pred, n_classes: int) -> np.ndarray:
    """(n_classes, n_classes) counts, rows = true class, columns = predicted."""
    m = np.zeros((n_classes, n_classes), int)
    np.add.at(m, (np.asarray(y_true), np.asarray(y_pred)), 1)
    return m


def accuracy(y_true, y_pred) -> float:
    return float(np.mean(np.asarray(y_true) == np.asarray(y_pred)))


def macro_f1(y_true, y_pred, n_classes: int) -> float:
    m = confusion(y_true, y_pred, n_classes)
    tp = np.diag(m).astype(float)
    denom = m.sum(0) + m.sum(1)
    f1 = np.where(denom > 0, 2 * tp / np.maximum(denom, 1), 0.0)
    return float(f1.mean())


def cohen_kappa(y_true, y_pred, n_classes: int) -> float:
    """κ = (p_o − p_e)/(1 − p_e); 0 = chance agreement, 1 = perfect."""
    m = confusion(y_true, y_pred, n_classes).astype(float)
    n = m.sum()
    p_o = np.trace(m) / n
    p_e = (m.sum(0) * m.sum(1)).sum() / n**2
    return float((p_o - p_e) / (1 - p_e)) if p_e < 1 else 0.0


def mcnemar(y_true, pred_a, pred_b) -> dict:
    """McNemar's test on the same trials (statsmodels): b = A right & B wrong, c = A wrong & B right;
    the χ² statistic with continuity correction, (|b − c| − 1)² / (b + c), and its p, as the study reports,
    beside the exact two-sided binomial p (the one to trust when b + c is small)."""
    from statsmodels.stats.contingency_tables import mcnemar as sm_mcnemar

    y = np.asarray(y_true)
    a_ok, b_ok = np.asarray(pred_a) == y, np.asarray(pred_b) == y
    table = [[int(np.sum(a_ok & b_ok)), int(np.sum(a_ok & ~b_ok))],
             [int(np.sum(~a_ok & b_ok)), int(np.sum(~a_ok & ~b_ok))]]
    b, c = table[0][1], table[1][0]
    if b + c == 0:
        return {"a_only": 0, "b_only": 0, "chi2": 0.0, "p_chi2": 1.0, "p": 1.0}
    chi = sm_mcnemar(table, exact=False, correction=True)
    exact = sm_mcnemar(table, exact=True)
    return {"a_only": b, "b_only": c, "chi2": float(chi.statistic), "p_chi2": float(chi.pvalue),
            "p": float(exact.pvalue)}


def summary(y_true, y_pred, n_classes: int) -> dict:
    return {"accuracy": accuracy(y_true, y_pred), "macro_f1": macro_f1(y_true, y_pred, n_classes),
            "kappa": cohen_kappa(y_true, y_pred, n_classes)}

"""Classification metrics: confusion matrix, per-class precision / recall / F1, ROC and AUC."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy.stats import rankdata


def confusion_matrix(
    true_idx: npt.NDArray[np.intp], pred_idx: npt.NDArray[np.intp], n_classes: int
) -> npt.NDArray[np.int64]:
    """(k, k) counts: row = true class, column = predicted class."""
    true_idx, pred_idx = np.asarray(true_idx, dtype=int), np.asarray(pred_idx, dtype=int)
    assert true_idx.shape == pred_idx.shape, (true_idx.shape, pred_idx.shape)
    out = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(out, (true_idx, pred_idx), 1)
    return out


def per_class_scores(
    confusion: npt.NDArray[np.int64], classes: Sequence[str]
) -> dict[str, dict[str, float]]:
    """Precision, recall, F1 and support per class (0 where undefined, as scikit-learn does)."""
    c = np.asarray(confusion, dtype=float)
    tp = np.diag(c)
    predicted, actual = c.sum(axis=0), c.sum(axis=1)
    out = {}
    for i, name in enumerate(classes):
        p = tp[i] / predicted[i] if predicted[i] else 0.0
        r = tp[i] / actual[i] if actual[i] else 0.0
        f1 = 2 * p * r / (p + r) if p + r else 0.0
        out[name] = {
            "precision": float(p),
            "recall": float(r),
            "f1": float(f1),
            "support": int(actual[i]),
        }
    return out


def binary_auc(positive: npt.NDArray[np.bool_], score: npt.NDArray[np.float64]) -> float:
    """ROC AUC as the Mann-Whitney statistic (ties count half); nan with one class only."""
    positive = np.asarray(positive, dtype=bool)
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def roc_curve(
    positive: npt.NDArray[np.bool_], score: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(fpr, tpr) at every distinct threshold, from (0, 0) to (1, 1)."""
    positive = np.asarray(positive, dtype=bool)
    order = np.argsort(-np.asarray(score, dtype=float), kind="stable")
    s, pos = np.asarray(score)[order], positive[order]
    # One point per distinct score: the last index of each run of ties.
    last = np.r_[np.flatnonzero(np.diff(s)), s.size - 1]
    tp = np.cumsum(pos)[last]
    fp = (last + 1) - tp
    n_pos, n_neg = max(int(pos.sum()), 1), max(int((~pos).sum()), 1)
    return np.r_[0.0, fp / n_neg], np.r_[0.0, tp / n_pos]


def one_vs_rest_auc(
    true_idx: npt.NDArray[np.intp], proba: npt.NDArray[np.float64]
) -> dict[int, float]:
    """Each class's AUC of its probability against the rest."""
    true_idx = np.asarray(true_idx, dtype=int)
    return {k: binary_auc(true_idx == k, proba[:, k]) for k in range(proba.shape[1])}

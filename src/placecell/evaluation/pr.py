"""Precision, recall and F1max of the top-1 retrieval over a score threshold (the loop-closure
view).

Re-exported by :mod:`placecell.evaluation.metrics`, which applies it per map and query set to *all*
queries, matched and unmatched. The definitions, for one query set of one map and one radius R:

- every query has a top-1 retrieval with a score (higher = more similar); it is **accepted**
  at threshold τ when score ≥ τ (a query with nothing retrieved, NaN score, never is);
- **correct**: the top-1 lies within R of the query's true position (under the evaluation's
  distance: cell centre or exact pose);
- **positives**: the queries that have at least one database scan within R (same distance);
  this is the recall denominator, and it does not depend on τ or on the model;
- precision(τ) = correct accepted / accepted; recall(τ) = correct accepted / positives;
  F1 = 2PR / (P + R); **F1max** is the largest F1 over every τ that is a top-1 score (all ties
  at one score are accepted together), reported with its τ, P, R and the counts behind them.

A query with no database scan within R can only be a false positive; this is how an unmatched
query whose top-1 scores high lowers precision.

Example::

    >>> import numpy as np
    >>> best = f1_max(np.array([0.9, 0.8, 0.7]), np.array([True, False, True]), num_positives=2)
    >>> round(best["f1max"], 3), best["threshold"], best["accepted"], best["true_positives"]
    (0.8, 0.7, 3, 2)
"""

from __future__ import annotations

import numpy as np


def pr_curve(score: np.ndarray, correct: np.ndarray, num_positives: int) -> dict[str, np.ndarray]:
    """Precision and recall of the top-1 retrieval over the threshold τ (accept if score ≥ τ).

    Returns ``thresholds`` (descending, one per distinct score), ``precision``, ``recall``, ``f1``,
    and the counts ``accepted`` and ``true_positives`` at each threshold.
    Queries with a NaN score (nothing retrieved) are never accepted.
    """
    score = np.asarray(score, dtype=np.float64)
    correct = np.asarray(correct, dtype=bool)
    keep = ~np.isnan(score)
    score, correct = score[keep], correct[keep]
    order = np.argsort(-score, kind="stable")
    s, c = score[order], correct[order]
    tp = np.cumsum(c)
    fp = np.cumsum(~c)
    last = np.r_[s[1:] != s[:-1], True] if len(s) else np.zeros(0, dtype=bool)
    tp, fp, thr = tp[last].astype(np.float64), fp[last].astype(np.float64), s[last]
    precision = tp / np.maximum(tp + fp, 1.0)
    rec = tp / num_positives if num_positives > 0 else np.full_like(tp, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(precision + rec > 0, 2 * precision * rec / (precision + rec), 0.0)
    return {
        "thresholds": thr,
        "precision": precision,
        "recall": rec,
        "f1": f1,
        "accepted": (tp + fp).astype(np.int64),
        "true_positives": tp.astype(np.int64),
    }


def f1_max(score: np.ndarray, correct: np.ndarray, num_positives: int) -> dict[str, float | int]:
    """The best F1 over τ with the precision, recall, threshold and counts where it is reached.

    Keys: ``f1max``, ``threshold``, ``precision``, ``recall``, ``positives`` (the recall
    denominator), ``accepted`` and ``true_positives`` at that threshold. NaN (counts 0) when
    there is no positive or no scored query.
    """
    curve = pr_curve(score, correct, num_positives)
    counts = {"positives": int(max(num_positives, 0))}
    if len(curve["f1"]) == 0 or num_positives <= 0:
        nan = float("nan")
        return {
            "f1max": nan,
            "threshold": nan,
            "precision": nan,
            "recall": nan,
            **counts,
            "accepted": 0,
            "true_positives": 0,
        }
    i = int(np.nanargmax(curve["f1"]))
    return {
        "f1max": float(curve["f1"][i]),
        "threshold": float(curve["thresholds"][i]),
        "precision": float(curve["precision"][i]),
        "recall": float(curve["recall"][i]),
        **counts,
        "accepted": int(curve["accepted"][i]),
        "true_positives": int(curve["true_positives"][i]),
    }

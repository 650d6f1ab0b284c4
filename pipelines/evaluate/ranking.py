"""Per-sample classification quality: confusion at a threshold, ROC-AUC and PR-AUC.

These judge the raw per-sample score (no continuous filter); the event metrics judge alarms.
AUCs are rank statistics over the distinct score values (ties counted half), from one sort of
the scores with the label packed in, so one hour at 1 kHz costs one sort and a few passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Confusion", "confusion_at", "ranking_aucs"]


@dataclass(frozen=True)
class Confusion:
    """Per-sample counts at one threshold (predicted collision = score > threshold)."""

    threshold: float
    tp: int
    fp: int
    fn: int
    tn: int

    @property
    def precision(self) -> float | None:
        """Return tp / (tp + fp), None when nothing was predicted a collision."""
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else None

    @property
    def recall(self) -> float | None:
        """Return tp / (tp + fn), None when no sample is a collision."""
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else None

    @property
    def f1(self) -> float | None:
        """Return 2 tp / (2 tp + fp + fn), None when there is neither a collision nor an alarm."""
        denom = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / denom if denom else None


def confusion_at(score: np.ndarray, label: np.ndarray, threshold: float) -> Confusion:
    """Return the per-sample confusion counts of ``score > threshold`` against the label."""
    predicted = score > threshold
    tp = int(np.count_nonzero(predicted & label))
    fp = int(np.count_nonzero(predicted)) - tp
    positives = int(np.count_nonzero(label))
    fn = positives - tp
    tn = int(label.shape[0]) - positives - fp
    return Confusion(float(threshold), tp, fp, fn, tn)


def _positive_groups(score: np.ndarray, label: np.ndarray) -> tuple[np.ndarray, ...]:
    """Return, per distinct score held by a collision sample (ascending), the counts
    (collision samples with it, free samples below it, free samples tied with it) and N free.

    One sort of a packed key: the score's IEEE bits (monotonic for values >= 0) shifted left
    once, with the label in the lowest bit, so tied free samples sort just before the collision
    ones. Only the collision samples are visited after the sort.
    """
    if score.dtype not in (np.float32, np.float64):
        score = score.astype(np.float64)
    as_uint = np.uint32 if score.dtype == np.float32 else np.uint64
    plus_zero = score + score.dtype.type(0.0)  # turns -0.0 into +0.0 so bits order like values
    key = (plus_zero.view(as_uint) << as_uint(1)) | label.view(np.uint8)
    key.sort()
    at = np.flatnonzero((key & as_uint(1)).astype(bool))  # sorted positions of collision samples
    n_neg = key.shape[0] - at.shape[0]
    if at.size == 0:
        return at, at, at, n_neg
    first = np.flatnonzero(np.r_[True, key[at[1:]] != key[at[:-1]]])  # index into `at`
    pos_count = np.diff(np.append(first, at.shape[0]))
    group_start = np.searchsorted(key, key[at[first]] - as_uint(1), side="left")  # first tied free one
    neg_tied = at[first] - group_start
    neg_below = group_start - first  # positions before the group minus the collision samples there
    return pos_count, neg_below, neg_tied, n_neg


def ranking_aucs(score: np.ndarray, label: np.ndarray) -> tuple[float | None, float | None]:
    """Return (ROC-AUC, PR-AUC) of a per-sample score; each None when a class is absent.

    ROC-AUC is the Mann–Whitney probability that a collision sample outscores a free sample
    (ties count half). PR-AUC is the average precision: the mean, over collision samples, of
    the precision at the threshold equal to that sample's score (ties share one threshold).
    """
    pos_count, neg_below, neg_tied, n_neg = _positive_groups(np.asarray(score), np.asarray(label, bool))
    n_pos = int(pos_count.sum())
    if n_pos == 0:
        return None, None
    pos_at_or_above = n_pos - (np.cumsum(pos_count) - pos_count)
    neg_at_or_above = n_neg - neg_below
    precision = pos_at_or_above / (pos_at_or_above + neg_at_or_above)
    pr_auc = float(np.dot(pos_count, precision) / n_pos)
    if n_neg == 0:
        return None, pr_auc
    wins = np.dot(pos_count.astype(np.float64), neg_below + 0.5 * neg_tied)
    return float(wins / (float(n_pos) * float(n_neg))), pr_auc

"""Alarms from a per-sample collision probability: threshold, continuous filter, K-member AND.

Detection = probability strictly above the threshold, evaluated every sample; the comparison
runs in the probability's own dtype (a float32 score equal to float32(0.99) is not above 0.99),
as a float32 runtime on the unit would compare. The continuous
filter (CF, Park et al.; reference/003 §III-D) raises the alarm at sample k only when the
probability has stayed above the threshold for the last t_c ms (samples k − t_c + 1 … k), so a
step at the onset alarms t_c − 1 samples later; t_c = 1 ms means no filter. The ensemble raises
an alarm only when all K members are above the threshold at the same sample (reference/003
Appendix A-2b), then the CF applies to that AND. Because every member uses the same threshold,
the AND equals thresholding the element-wise minimum of the members, and CF on the AND equals
the AND of the members' CF outputs, so the order does not change the alarms.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pipelines.evaluate._checks import (
    as_members,
    as_probability,
    check_dt,
    check_threshold,
    samples_from_ms,
)
from pipelines.evaluate.events import segment_start_mask

__all__ = ["alarms_from_probability", "continuous_filter", "ensemble_alarms", "ensemble_probability"]


def _all_in_window(mask: np.ndarray, length: int) -> np.ndarray:
    """Return out[k] = all(mask[k − length + 1 … k]) (False for k < length − 1), in O(log length) passes."""
    out = mask.copy()
    span = 1
    while span * 2 <= length:
        out[span:] &= out[:-span].copy()
        out[:span] = False
        span *= 2
    rest = length - span
    if rest:
        out[rest:] &= out[:-rest].copy()
        out[:rest] = False
    return out


def continuous_filter(above: np.ndarray, cf_samples: int, segment_start: np.ndarray) -> np.ndarray:
    """Return alarms: True where ``above`` held for the last ``cf_samples`` samples of one segment."""
    above = np.asarray(above, dtype=bool)
    if cf_samples <= 1:
        return above.copy()
    # continues[k]: sample k − 1 was above and lies in the same segment as sample k
    continues = np.zeros_like(above)
    np.greater(above[:-1], segment_start[1:], out=continues[1:])
    return above & _all_in_window(continues, cf_samples - 1)


def alarms_from_probability(
    probability: ArrayLike,
    threshold: float = 0.99,
    cf_ms: float = 1,
    dt_s: float = 1e-3,
    segments: ArrayLike | None = None,
) -> np.ndarray:
    """Return the per-sample alarm (bool) of a detector: p > threshold held for cf_ms ms (CF).

    ``cf_ms`` is the continuous-filter interval t_c in ms (1 ms at 1 kHz = no filter); the filter
    restarts at every segment start (``segments``: bool mask or start offsets).
    """
    p = as_probability(probability)
    dt = check_dt(dt_s)
    cf_samples = samples_from_ms(cf_ms, dt, "cf_ms", minimum=1)
    above = p > check_threshold(threshold)
    return continuous_filter(above, cf_samples, segment_start_mask(segments, p.shape[0]))


def ensemble_probability(members: ArrayLike) -> np.ndarray:
    """Return the AND-ensemble score: element-wise minimum of the K members' probabilities.

    ``members`` is a list of K equally long probability arrays or a [K, n] array; thresholding
    this score at t is exactly "all members above t".
    """
    stacked = as_members(members)
    return stacked.min(axis=0)


def ensemble_alarms(
    members: ArrayLike,
    threshold: float = 0.99,
    cf_ms: float = 1,
    dt_s: float = 1e-3,
    segments: ArrayLike | None = None,
) -> np.ndarray:
    """Return the K-member AND ensemble alarm: all members above threshold, then the CF of cf_ms."""
    return alarms_from_probability(ensemble_probability(members), threshold, cf_ms, dt_s, segments)

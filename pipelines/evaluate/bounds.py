"""One-sided upper confidence bounds for the counts of the evaluation contract.

"0 misses out of 60" and "0 out of 600" are not the same evidence; the gates read these bounds.
"""

from __future__ import annotations

from scipy.stats import beta, chi2

from pipelines.evaluate.errors import EvaluationInputError

__all__ = ["clopper_pearson_upper", "poisson_rate_upper"]


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise EvaluationInputError(f"confidence must be in (0, 1), got {confidence!r}")


def clopper_pearson_upper(failures: int, trials: int, confidence: float = 0.95) -> float | None:
    """Return the one-sided Clopper–Pearson upper bound of a failure rate (e.g. the DF rate).

    ``failures`` missed collisions out of ``trials`` collision events; None when there are no
    trials (no evidence at all). With 0 failures this is 1 − (1 − confidence)^(1/trials).
    """
    _check_confidence(confidence)
    if trials < 0 or failures < 0 or failures > trials:
        raise EvaluationInputError(f"need 0 <= failures <= trials, got {failures} of {trials}")
    if trials == 0:
        return None
    if failures == trials:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, trials - failures))


def poisson_rate_upper(count: int, exposure_hours: float, confidence: float = 0.95) -> float | None:
    """Return the one-sided exact Poisson upper bound of a rate per hour (e.g. FPn per hour).

    ``count`` events seen in ``exposure_hours`` hours of free motion; the bound on the expected
    count is chi2.ppf(confidence, 2 (count + 1)) / 2. None when there is no exposure.
    """
    _check_confidence(confidence)
    if count < 0 or exposure_hours < 0:
        raise EvaluationInputError(f"need count >= 0 and exposure >= 0 h, got {count} in {exposure_hours} h")
    if exposure_hours == 0:
        return None
    return float(chi2.ppf(confidence, 2 * (count + 1)) / 2.0 / exposure_hours)

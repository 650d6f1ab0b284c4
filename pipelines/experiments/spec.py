"""What an experiment is: the table lines it regenerates and the models each line needs.

A ``ModelSpec`` names one trainable configuration (detector type, input version, share of the
training data); the runner trains it once per seed and caches it, so tables that share a model
(e.g. MNN Ver 4 on all the data in Tables IV, V, VIII, IX, X) train it once. A ``Variant`` is one
line of a table: a label equal to the paper's method label, the models it combines (two = an AND
ensemble, reference/003 Appendix A-2b) and the continuous filter it is evaluated with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["CF_MS", "GRACE_MS", "THRESHOLD", "ExperimentSpec", "ModelSpec", "Variant"]

#: Evaluation settings of reference/003 §III: alarm above 0.99, CF t_c = 3 ms where a table says CF.
THRESHOLD = 0.99
CF_MS = 3.0
NO_CF_MS = 1.0
GRACE_MS = 50.0
#: Detectors that fit deterministically (no random initialisation): trained once, not per seed.
DETERMINISTIC = frozenset({"mob"})


@dataclass(frozen=True)
class ModelSpec:
    """A trainable configuration: detector (mnn, fc, cnn1d, mob), input (ver1..ver4), data share."""

    detector: str
    input: str | None = "ver4"
    data_fraction: float = 1.0
    #: A named option preset of the detector, e.g. 'ksigma' (MOB thresholds k·σ instead of the paper's).
    preset: str = ""

    @property
    def deterministic(self) -> bool:
        """Return True when the fit has no random initialisation (one model stands for every seed)."""
        return self.detector in DETERMINISTIC

    @property
    def name(self) -> str:
        """Return a short readable name, e.g. 'mnn-ver4' or 'fc-ver4-25%'."""
        parts = [self.detector] + ([self.input] if self.input and not self.deterministic else [])
        parts += [self.preset] if self.preset else []
        if self.data_fraction != 1.0:
            parts.append(f"{self.data_fraction * 100:g}%")
        return "-".join(parts)


@dataclass(frozen=True)
class Variant:
    """One table line: paper label (and setting), the model(s) it uses, the CF it is evaluated with."""

    label: str
    model: ModelSpec
    cf_ms: float = NO_CF_MS
    ensemble: int = 1
    setting: str = ""


@dataclass(frozen=True)
class ExperimentSpec:
    """One experiment: its CLI name, the paper table it regenerates, its lines and how it is shown."""

    name: str
    paper_table: str
    title: str
    variants: tuple[Variant, ...]
    kind: Literal["detection", "sample"] = "detection"
    setting_name: str = ""
    question: str = ""
    #: Pairs of lines to compare directly: ((label, setting), (label, setting)), e.g. MNN 25 % vs FC 100 %.
    comparisons: tuple[tuple[tuple[str, str], tuple[str, str]], ...] = ()

    def models(self) -> list[ModelSpec]:
        """Return the distinct model configurations the experiment needs, in table order."""
        return list(dict.fromkeys(v.model for v in self.variants))

"""Table VIII: false-positive handling on the MNN (Ver 4) — none, CF, a 2-network AND ensemble, both."""

from __future__ import annotations

from pipelines.experiments.spec import CF_MS, ExperimentSpec, ModelSpec, Variant

_MNN = ModelSpec("mnn", "ver4")

SPEC = ExperimentSpec(
    name="fp-handling", paper_table="VIII",
    title="Performance according to FP handling methods (MNN, input Ver 4)",
    variants=(Variant("w/o FP handling", _MNN),
              Variant("CF", _MNN, cf_ms=CF_MS),
              Variant("Ensemble", _MNN, ensemble=2),
              Variant("CF w/ Ensemble", _MNN, cf_ms=CF_MS, ensemble=2)),
    question="Do CF and the ensemble each cut FPn at some cost in DD, and both together the most?",
)

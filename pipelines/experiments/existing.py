"""Table V: the MNN (Ver 4) against existing methods, with and without the CF (reference/003 §III-D).

Existing methods: the 1-D CNN with Ver 2 (Park et al.) and MOB + friction model (Lee et al.) with
the paper's thresholds; beyond the paper, the same MOB with k·σ thresholds chosen on training data
(its paper columns stay empty). CF = continuous filter, t_c = 3 ms.
"""

from __future__ import annotations

from pipelines.experiments.spec import CF_MS, ExperimentSpec, ModelSpec, Variant

_METHODS = (("MNN", ModelSpec("mnn", "ver4")), ("1D CNN", ModelSpec("cnn1d", "ver2")),
            ("MOB", ModelSpec("mob", None)),
            # beyond the paper: MOB + friction with k·σ thresholds chosen on the training data
            ("MOB kσ", ModelSpec("mob", None, preset="ksigma")))

SPEC = ExperimentSpec(
    name="existing", paper_table="V",
    title="Performance of existing methods and MNN",
    variants=tuple(v for label, model in _METHODS
                   for v in (Variant(label, model), Variant(f"{label} w/ CF", model, cf_ms=CF_MS))),
    question="Does the MNN beat the 1D CNN (Ver 2) and MOB + friction in DF, DD and FPn, and does the CF "
             "trade false alarms for delay as in the paper?",
)

"""Table IX: per-sample precision, recall and F1 at thresholds 0.5 and 0.99 (reference/003 App. B).

The paper's 1-D CNN here is the one of Table V (input Ver 2); ROC-AUC is reported beside it.
"""

from __future__ import annotations

from pipelines.experiments.spec import ExperimentSpec, ModelSpec, Variant

SAMPLE_THRESHOLDS = (0.5, 0.99)

SPEC = ExperimentSpec(
    name="thresholds", paper_table="IX",
    title="F1 score of MNN, 1D CNN and MOB at thresholds 0.5 and 0.99",
    variants=(Variant("MNN", ModelSpec("mnn", "ver4")),
              Variant("1D CNN", ModelSpec("cnn1d", "ver2")),
              Variant("MOB", ModelSpec("mob", None))),
    kind="sample",
    question="Does the MNN keep the highest recall and F1 at both thresholds, with precision near 1?",
)

"""Table III: network structure with input Ver 1 — FC vs 1-D CNN vs MNN (reference/003 §III-A)."""

from __future__ import annotations

from pipelines.experiments.spec import ExperimentSpec, ModelSpec, Variant

SPEC = ExperimentSpec(
    name="structure", paper_table="III",
    title="Performance according to the network structure (input Ver 1)",
    variants=(Variant("FC", ModelSpec("fc", "ver1")),
              Variant("1D CNN", ModelSpec("cnn1d", "ver1")),
              Variant("MNN", ModelSpec("mnn", "ver1"))),
    question="Does the twin reproduce the paper's ordering MNN < 1D CNN < FC in FPn (and in DF, DD)?",
)

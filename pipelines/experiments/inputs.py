"""Table IV: input versions Ver 1–Ver 4 on the MNN (reference/003 §III-B)."""

from __future__ import annotations

from pipelines.experiments.spec import ExperimentSpec, ModelSpec, Variant

SPEC = ExperimentSpec(
    name="inputs", paper_table="IV",
    title="Performance according to the input variable (MNN)",
    variants=tuple(Variant(f"Ver {v}", ModelSpec("mnn", f"ver{v}")) for v in (1, 2, 3, 4)),
    question="Is Ver 4 (τ_MOB, q̇, q_d − q, q̇_d − q̇) the best input in DF, DD and FPn, as in the paper?",
)

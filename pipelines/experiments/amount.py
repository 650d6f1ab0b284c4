"""Table X (and Fig. 4 g–i): FC, MNN and 1-D CNN with Ver 4 on 25/50/75/100 % of the training data."""

from __future__ import annotations

from pipelines.experiments.paper import DATA_AMOUNTS
from pipelines.experiments.spec import ExperimentSpec, ModelSpec, Variant

FRACTIONS = (0.25, 0.5, 0.75, 1.0)

SPEC = ExperimentSpec(
    name="amount", paper_table="X",
    title="Performance according to the amount of data on FC, MNN and 1D CNN (input Ver 4)",
    variants=tuple(Variant(label, ModelSpec(detector, "ver4", fraction), setting=amount)
                   for fraction, amount in zip(FRACTIONS, DATA_AMOUNTS, strict=True)
                   for label, detector in (("FC", "fc"), ("MNN", "mnn"), ("1D CNN", "cnn1d"))),
    setting_name="Data",
    comparisons=((("MNN", "25%"), ("FC", "100%")), (("MNN", "25%"), ("1D CNN", "100%"))),
    question="Is the MNN with 25 % of the data comparable to FC and 1D CNN with 100 %, as in the paper?",
)

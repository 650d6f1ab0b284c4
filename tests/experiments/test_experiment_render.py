"""The Markdown table of an experiment, rendered from a small hand-made result set."""

from __future__ import annotations

from pipelines.experiments.paper import table
from pipelines.experiments.render import render_markdown
from pipelines.experiments.results import ExperimentResult, Metrics, Provenance, VariantResult, spread
from pipelines.experiments.spec import ExperimentSpec, ModelSpec, Variant


def _m(events: int, missed: int, dd: float | None, fp: int, hours: float, f1: float = 0.9) -> Metrics:
    return Metrics(events=events, missed=missed, dd_mean_ms=dd, dd_p95_ms=None, false_positives=fp,
                   free_motion_hours=hours, fpn_per_hour=fp / hours, fpn_per_hour_upper95=None,
                   precision={"0.5": 0.99, "0.99": 1.0}, recall={"0.5": 0.8, "0.99": 0.7},
                   f1={"0.5": f1, "0.99": f1 - 0.1}, roc_auc=0.95)


PROVENANCE = Provenance(
    command="fleet experiment structure --scale 0.25 --out docs/experiments --seeds 2", commit="abc1234",
    generated_utc="2025-01-02 03:04 UTC", scale=0.25, robot="ur5", serial="EXP-U1", fleet_seed=1,
    twin_config_sha256="0123456789abcdef" * 4, seeds=[0, 1], max_epochs=20, threshold=0.99, grace_ms=50.0,
    cf_ms=3.0, train_minutes={"free_motion": {0.0: 30.0, 2.0: 30.0},
                              "collision_session": {0.0: 17.5, 2.0: 17.5}},
    test_minutes={"free_motion": {0.0: 3.75}, "collision_session": {0.0: 1.25}}, wall_s=61.0)

SPEC = ExperimentSpec("structure", "III", "Performance according to the network structure (input Ver 1)",
                      (Variant("FC", ModelSpec("fc", "ver1")), Variant("MNN", ModelSpec("mnn", "ver1"))),
                      question="Is MNN < FC in FPn?")

RESULT = ExperimentResult(experiment="structure", paper_table="III", provenance=PROVENANCE, variants=[
    VariantResult(label="FC", cf_ms=1.0, members=["fc-ver1 s0", "fc-ver1 s1"],
                  total=[_m(15, 2, 30.0, 40, 0.25), _m(15, 1, 34.0, 60, 0.25)],
                  per_tool={0.0: [_m(15, 2, 30.0, 40, 0.25), _m(15, 1, 34.0, 60, 0.25)]}),
    VariantResult(label="MNN", cf_ms=1.0, members=["mnn-ver1 s0", "mnn-ver1 s1"],
                  total=[_m(15, 0, 12.5, 5, 0.25), _m(15, 0, 12.5, 5, 0.25)],
                  per_tool={0.0: [_m(15, 0, 12.5, 5, 0.25), _m(15, 0, 12.5, 5, 0.25)]}),
])

EXPECTED = """\
# Table III on the twin: Performance according to the network structure (input Ver 1)

Command: `fleet experiment structure --scale 0.25 --out docs/experiments --seeds 2`

- commit `abc1234`, generated 2025-01-02 03:04 UTC, 61 s wall time
- twin: robot `ur5`, unit `EXP-U1` (fleet seed 1), twin config `0123456789ab`, \
scale 0.25 of the paper's volumes
- training data (Table I × scale): collision session 17.5 min per tool (0, 2 kg); \
free motion 30 min per tool (0, 2 kg)
- test data (Table II × scale): collision session 1.25 min per tool (0 kg); \
free motion 3.75 min per tool (0 kg)
- seeds 0, 1 (max epochs: 20); threshold 0.99, grace 50 ms, CF t_c = 3 ms where a line says CF
- paper (reference/003 Table III): input Ver 1, threshold 0.99, unit 1 test set (Table II); \
average of 3 models

Twin cells: mean over seeds, (min–max) across seeds when they differ. FPn/h is per hour of free motion \
on both sides (the paper's per-tool counts are over 15 min, its totals over 60 min).

Question: Is MNN < FC in FPn?

| Tool | Method | DF twin | DF paper | DD ms twin | DD ms paper | FPn/h twin | FPn/h paper |
|---|---|---|---|---|---|---|---|
| 0 kg | FC | 1.5/15 (1–2) | 8/62 | 32.0 (30.0–34.0) | 40.5 | 200 (160–240) | 320 |
| 0 kg | MNN | 0/15 | 0/62 | 12.5 | 15.8 | 20.0 | 52.0 |
| Total | FC | 1.5/15 (1–2) | 46/245 | 32.0 (30.0–34.0) | 37.9 | 200 (160–240) | 293 |
| Total | MNN | 0/15 | 1/245 | 12.5 | 14.4 | 20.0 | 54.0 |

Ordering of the Total rows (lower is better):
- FPn/h: twin MNN < FC; paper MNN < FC → **same order**
- DF: twin MNN < FC; paper MNN < FC → **same order**
- DD: twin MNN < FC; paper MNN < FC → **same order**
"""


def test_detection_table_renders_twin_beside_paper_with_provenance() -> None:
    assert render_markdown(RESULT, SPEC, table("III")) == EXPECTED


def test_a_line_missing_from_the_paper_shows_dashes_and_stays_out_of_the_ordering() -> None:
    spec = ExperimentSpec("existing", "V", "t", (Variant("MOB", ModelSpec("mob", None)),
                                                 Variant("MOB w/ CF", ModelSpec("mob", None), cf_ms=3.0),
                                                 Variant("MOB kσ", ModelSpec("mob", None, preset="ksigma"))))

    def line(label: str, missed: int, dd: float, fp: int) -> VariantResult:
        return VariantResult(label=label, cf_ms=1.0, members=["m"], total=[_m(10, missed, dd, fp, 1.0)],
                             per_tool={})

    result = RESULT.model_copy(update={"variants": [line("MOB", 1, 20.0, 9), line("MOB w/ CF", 1, 22.0, 12),
                                                    line("MOB kσ", 3, 25.0, 2)], "paper_table": "V"})
    text = render_markdown(result, spec, table("V"))
    assert "| Total | MOB kσ | 3/10 | — | 25.0 | — | 2.0 | — |" in text
    assert "- FPn/h: twin MOB < MOB w/ CF; paper MOB w/ CF < MOB → **different order**" in text
    assert "- DF: twin MOB = MOB w/ CF; paper MOB < MOB w/ CF → **different order**" in text
    assert "- DD: twin MOB < MOB w/ CF; paper MOB < MOB w/ CF → **same order**" in text
    assert "Notes on the paper's table:" in text


def test_direct_comparisons_say_lower_or_higher_on_both_sides() -> None:
    from pipelines.experiments import amount

    variants = [VariantResult(label=label, setting=setting, cf_ms=1.0, members=["m"],
                              total=[_m(10, missed, 15.0, fp, 1.0)], per_tool={})
                for label, setting, missed, fp in (("MNN", "25%", 0, 50), ("FC", "100%", 1, 40),
                                                   ("1D CNN", "100%", 2, 90))]
    text = render_markdown(RESULT.model_copy(update={"variants": variants, "paper_table": "X"}), amount.SPEC,
                           table("X"))
    assert ("- FPn/h of MNN 25% vs FC 100%: twin 50.0 vs 40.0 (higher); "
            "paper 44.0 vs 262 (lower) → **differs**") in text
    assert "- DF of MNN 25% vs 1D CNN 100%: twin 0 vs 2 (lower); paper 1 vs 1 (equal) → **differs**" in text


def test_sample_table_shows_precision_recall_f1_at_both_thresholds_and_ranks_by_f1() -> None:
    spec = ExperimentSpec("thresholds", "IX", "F1", (Variant("MNN", ModelSpec("mnn")),
                                                     Variant("MOB", ModelSpec("mob", None))), kind="sample")
    variants = [VariantResult(label="MNN", cf_ms=1.0, members=["a"], total=[_m(1, 0, 1.0, 1, 1.0, 0.95)],
                              per_tool={0.0: [_m(1, 0, 1.0, 1, 1.0, 0.95)]}),
                VariantResult(label="MOB", cf_ms=1.0, members=["b"], total=[_m(1, 0, 1.0, 1, 1.0, 0.6)],
                              per_tool={0.0: [_m(1, 0, 1.0, 1, 1.0, 0.6)]})]
    text = render_markdown(RESULT.model_copy(update={"variants": variants}), spec, table("IX"))
    assert ("| 0 kg | MNN | 0.5 | 0.9900 | 0.9995 | 0.8000 | 0.9507 | 0.9500 | 0.9745 | 0.9500 | 0.9641 |"
            in text)
    assert "| Total | MOB | 0.99 | 0.9900 | — | 0.7000 | — | 0.5000 | — | 0.9500 | — |" not in text
    assert "| Total | MOB | 0.99 | 1.0000 | — | 0.7000 | — | 0.5000 | — | 0.9500 | — |" in text
    assert "- F1 @ 0.5: twin MOB < MNN; paper MOB < MNN → **same order**" in text


def test_spread_ignores_missing_values() -> None:
    assert spread([None, 2.0, 4.0]).model_dump() == {"mean": 3.0, "low": 2.0, "high": 4.0, "n": 2}
    assert spread([None]).mean is None

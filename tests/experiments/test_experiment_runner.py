"""Experiment plumbing on real twin data with the real MOB + friction detector (no network training)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipelines.data.recording import read_recording
from pipelines.evaluate import evaluate_many
from pipelines.experiments import existing, fp_handling
from pipelines.experiments.datasets import build_dataset
from pipelines.experiments.results import ExperimentResult
from pipelines.experiments.runner import (
    EXPERIMENTS,
    ExperimentError,
    RunSettings,
    evaluate_experiment,
    needed_models,
    provenance,
    resolve,
    write_outputs,
)
from pipelines.experiments.scoring import member_sets, score_test_set
from pipelines.experiments.spec import ExperimentSpec, ModelSpec, Variant
from pipelines.experiments.training import take_fraction, train_models


def test_every_cli_experiment_is_registered_with_its_paper_table() -> None:
    assert {name: spec.paper_table for name, spec in EXPERIMENTS.items()} == {
        "structure": "III", "inputs": "IV", "amount": "X", "existing": "V", "fp-handling": "VIII",
        "thresholds": "IX"}
    assert [s.name for s in resolve(["all"])] == list(EXPERIMENTS)
    with pytest.raises(ExperimentError, match="unknown experiment 'tables'"):
        resolve(["tables"])


def test_seeds_ensembles_and_deterministic_fits() -> None:
    mnn = ModelSpec("mnn", "ver4")
    assert member_sets(Variant("x", mnn), 3) == [(0,), (1,), (2,)]
    assert member_sets(Variant("x", mnn, ensemble=2), 3) == [(0, 1), (0, 2), (1, 2)]
    assert member_sets(Variant("x", mnn, ensemble=2), 1) == [(0, 1)]
    assert member_sets(Variant("x", ModelSpec("mob", None)), 3) == [(0,)]
    assert needed_models([fp_handling.SPEC], 1) == [(mnn, 0), (mnn, 1)]
    shared = needed_models([existing.SPEC, fp_handling.SPEC], 3)
    assert len(shared) == len(set(shared)) == 3 + 3 + 1 + 1  # MNN and 1D CNN seeds, MOB twice (presets)


def test_run_settings_are_checked() -> None:
    for bad in ({"seeds": 0}, {"max_epochs": 0}, {"jobs": 0}):
        with pytest.raises(ExperimentError):
            RunSettings(scale=0.1, out_dir=Path("o"), work_dir=Path("w"), **bad).check()


def test_take_fraction_keeps_the_first_share_of_a_recording(tmp_path: Path) -> None:
    data = build_dataset(tmp_path, "EXP-U1", 2, 1e-5, jobs=1)
    rec = read_recording(data.train[0].path)
    quarter = take_fraction(rec, 0.25)
    assert len(quarter) == round(len(rec) * 0.25) and np.array_equal(quarter.q, rec.q[: len(quarter)])
    assert take_fraction(rec, 1.0) is rec


MOB_ONLY = ExperimentSpec("existing", "V", "MOB lines of Table V",
                          tuple(v for v in existing.SPEC.variants if v.model.detector == "mob"))


def test_mob_lines_of_table_v_end_to_end(tmp_path: Path) -> None:
    data = build_dataset(tmp_path / "work", "EXP-U1", 5, 0.003, jobs=1)  # about 1.7 min of twin data
    keys = needed_models([MOB_ONLY], 3)
    dirs = train_models(tmp_path / "work", data, keys, None, workers=1)
    test = score_test_set(data, dirs)
    stamps = sorted(p.stat().st_mtime_ns for paths in test.score_paths.values() for p in paths)
    assert sorted(p.stat().st_mtime_ns for paths in score_test_set(data, dirs).score_paths.values()
                  for p in paths) == stamps  # scores are cached, not recomputed
    settings = RunSettings(scale=0.003, out_dir=tmp_path / "out", work_dir=tmp_path / "work", seeds=3,
                           command="fleet experiment existing --scale 0.003")
    result = evaluate_experiment(MOB_ONLY, test, 3, provenance(settings, data, None))
    by_label = {v.label: v for v in result.variants}
    assert list(by_label) == ["MOB", "MOB w/ CF", "MOB kσ", "MOB kσ w/ CF"]
    # the table's numbers are the evaluation contract's, recomputed here directly
    mob = (keys[0][0], 0)
    free = [(np.load(p), lab, f.tool_kg, seg) for p, lab, seg, f in
            zip(test.score_paths[mob], test.labels, test.segments, test.files, strict=True)
            if f.scenario == "free_motion"]
    direct = evaluate_many(free, threshold=0.99, cf_ms=1, grace_ms=50)
    assert by_label["MOB"].total[0].false_positives == direct.false_positives
    assert by_label["MOB"].total[0].fpn_per_hour == pytest.approx(direct.fpn_per_hour)
    events = sum(int(np.count_nonzero(np.diff(lab.astype(np.int8)) == 1) + lab[0]) for lab in test.labels)
    assert by_label["MOB"].total[0].events == events > 0
    assert set(by_label["MOB"].per_tool) == {0.0, 2.0, 3.3, 5.0}
    md, js = write_outputs(result, MOB_ONLY, settings.out_dir)
    assert ExperimentResult.model_validate(json.loads(js.read_text())) == result
    assert "| Total | MOB kσ w/ CF |" in md.read_text()


def test_a_trained_mnn_and_its_two_seed_ensemble_are_evaluated(tmp_path: Path) -> None:
    """One MNN configuration, 2 seeds × 1 epoch in-process: single-model lines and the AND ensemble."""
    spec = ExperimentSpec("fp-handling", "VIII", "MNN lines", fp_handling.SPEC.variants)
    data = build_dataset(tmp_path / "work", "EXP-U1", 4, 1e-5, jobs=1)
    keys = needed_models([spec], 1)
    dirs = train_models(tmp_path / "work", data, keys, max_epochs=1, workers=1)
    assert sorted(d.name.split("-")[2] for d in dirs.values()) == ["s0", "s1"]
    test = score_test_set(data, dirs)
    result = evaluate_experiment(spec, test, 1, provenance(
        RunSettings(scale=1e-5, out_dir=tmp_path, work_dir=tmp_path / "work", seeds=1), data, None))
    lines = {v.label: v for v in result.variants}
    assert lines["Ensemble"].members == ["mnn-ver4 s0+s1"] and lines["CF"].members == ["mnn-ver4 s0"]
    single = [np.load(p) for p in test.score_paths[keys[0]]]
    other = [np.load(p) for p in test.score_paths[keys[1]]]
    alarms = sum(int(np.count_nonzero(a > 0.99)) for a in single)
    both = sum(int(np.count_nonzero(np.minimum(a, b) > 0.99)) for a, b in zip(single, other, strict=True))
    assert both <= alarms  # the AND ensemble alarms on a subset of one member's samples
    assert (tmp_path / "work" / "models").is_dir() and all((d / "train_config.json").is_file()
                                                            for d in dirs.values())

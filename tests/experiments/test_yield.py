"""`fleet experiment yield`: the yield's interval, the units' layout, the page, and a tiny twin run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from fleet.cli import app
from pipelines.experiments import yield_run
from pipelines.experiments.yield_experiment import YieldSettings, run_yield
from pipelines.experiments.yield_render import render_yield
from pipelines.experiments.yield_results import revisit_passes, summarize, yield_figure
from pipelines.experiments.yield_run import FreeMotionCheck, Recipe, UnitResult
from pipelines.experiments.yield_units import unit_fleet_config, unit_serials
from pipelines.sim.fleet import plan_fleet

runner = CliRunner()
LENIENT = Path(__file__).resolve().parents[1] / "lenient_gates.toml"


def test_yield_interval_matches_the_exact_binomial_interval():
    fig = yield_figure(19, 20)
    assert fig.share == pytest.approx(0.95)
    assert (fig.low95, fig.high95) == (pytest.approx(0.7513, abs=1e-4), pytest.approx(0.9987, abs=1e-4))
    every = yield_figure(20, 20)
    assert every.high95 == 1.0 and every.low95 == pytest.approx(0.8316, abs=1e-4)
    assert yield_figure(0, 5).low95 == 0.0
    assert yield_figure(0, 0).share is None
    with pytest.raises(ValueError, match="accepted <= units"):
        yield_figure(3, 2)


@given(st.integers(1, 300).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_yield_interval_holds_the_share(case):
    k, n = case
    fig = yield_figure(k, n)
    assert 0.0 <= fig.low95 <= fig.share <= fig.high95 <= 1.0
    if k < n:
        assert yield_figure(k + 1, n).low95 > fig.low95


def test_units_tune_first_then_are_held_out_with_tools_in_turn():
    units = unit_serials("ur5", 3, 2)
    assert [u[0] for u in units] == [f"UR5-YLD-000{i}" for i in range(1, 6)]
    assert [u[2] for u in units] == [False, False, False, True, True]
    assert [u[1] for u in units] == [0.0, 2.0, 3.3, 5.0, 0.0]


def test_a_unit_records_an_hour_of_upload_and_a_separate_revisit_session():
    jobs = plan_fleet(unit_fleet_config("ur5", 11, "UR5-YLD-0001", 3.3))
    upload = [j for j in jobs if j.split == "upload"]
    revisit = [j for j in jobs if j.split == "revisit"]
    assert sum(j.session.duration_s for j in upload) == 3600.0 and len(upload) == 6
    assert sum(j.session.duration_s for j in revisit) == 900.0
    assert {j.session.tool_kg for j in jobs} == {3.3}
    # another day: the revisit's moves and start warmth are drawn from another seed than the upload's
    assert upload[0].session.seed("ur5").entropy != revisit[0].session.seed("ur5").entropy
    assert upload[0].session.warmth_seed("ur5").entropy != revisit[0].session.warmth_seed("ur5").entropy


def _free(alarms: int, hours: float = 0.25) -> FreeMotionCheck:
    from pipelines.evaluate.bounds import poisson_rate_upper
    return FreeMotionCheck(false_alarms=alarms, hours=hours, fpn_per_hour=alarms / hours,
                           fpn_per_hour_upper95=poisson_rate_upper(alarms, hours))


def _result(serial: str, accepted: bool, failed: tuple[str, ...] = (), revisit: int = 0,
            held_out: bool = False) -> UnitResult:
    return UnitResult(serial=serial, tool_kg=0.0, held_out=held_out, recipe="shipped", spec_sha256="x",
                      accepted=accepted, failed_checks={f: {"measured": 21.0, "bound": None, "limit": 20.0}
                                                        for f in failed},
                      collision_ratio=0.05, threshold=0.99, tries=2, events=400, missed=2, df_rate_upper95=0.01,
                      dd_mean_ms=21.0 if failed else 15.0, dd_p95_ms=30.0, holdout=_free(0),
                      revisit=_free(revisit), revisit_baseline=_free(50), wall_s=90.0)


def test_summary_counts_failing_gates_and_the_revisit_check():
    rows = [_result("A", True), _result("B", True, revisit=2),
            _result("C", False, ("detection.dd_mean_ms",)),
            _result("D", False, ("detection.dd_mean_ms", "detection.dd_p95_ms"))]
    s = summarize(rows, "shipped", "tuning", limit_per_hour=20.0)
    assert (s.by_verdict.accepted, s.by_verdict.units) == (2, 4)
    # two false alarms in 15 min bound the rate at 25 /h: over the 20 /h limit
    assert not revisit_passes(rows[1], 20.0) and s.with_revisit.accepted == 1
    assert s.failed_gates == {"detection.dd_mean_ms": 2, "detection.dd_p95_ms": 1}
    assert s.revisit_false_alarms == 2 and s.revisit_baseline_false_alarms == 200


def _entry(results: list[UnitResult]) -> dict:
    gates = {"name": "default-v1", "threshold": 0.99, "cf_ms": 3.0,
             "detection": {"df_rate_upper95_max": 0.05, "dd_mean_ms_max": 20.0, "dd_p95_ms_max": 40.0},
             "false_positives": {"fpn_per_hour_upper95_max_cf": 20.0}}
    settings = {"command": "fleet experiment yield --robot ur5", "baseline": "b", "source_fleet": "f.toml",
                "tuning": 3, "held_out": 1}
    return {"settings": settings, "commit": "abc1234", "generated_utc": "2026-12-22 08:00 UTC", "wall_s": 10.0,
            "fleet_seed": 11, "twin_config_sha256": "t" * 64, "baseline_sha256": "b" * 64, "pool_sha256": "p" * 64,
            "pool_files": 2, "pool_minutes": 20.0, "upload_minutes": 60.0, "revisit_minutes": 15.0,
            "tools_kg": [0.0, 2.0], "gates": gates, "units": [],
            "recipes": {"shipped": {"name": "shipped", "summary": "as shipped", "job": {}}},
            "results": {"shipped": [r.model_dump(mode="json") for r in results]}}


def test_page_shows_each_group_its_yield_and_every_unit():
    rows = [_result("UR5-YLD-0001", True), _result("UR5-YLD-0002", False, ("detection.dd_mean_ms",)),
            _result("UR5-YLD-0003", True, revisit=3), _result("UR5-YLD-0004", True, held_out=True)]
    page = render_yield({"robots": {"ur5": _entry(rows)}}, "- a finding")
    assert "## Findings" in page and "- a finding" in page
    assert "| shipped | tuning | 2/3 = 67 %" in page and "| shipped | held-out | 1/1 = 100 %" in page
    assert "dd_mean_ms 21.0" in page and "accepted (revisit fails)" in page
    assert all(f"`UR5-YLD-000{i}`" in page for i in range(1, 5))
    assert "at commit `abc1234`" in page


def test_render_only_without_results_says_what_to_do(tmp_path):
    out = tmp_path / "yield.md"
    res = runner.invoke(app, ["experiment", "yield", "--render-only", "--out", str(out)])
    assert res.exit_code != 0 and "run the experiment once without --render-only" in res.output
    assert not out.exists()


def test_unknown_recipe_is_refused_before_anything_runs(tmp_path):
    res = runner.invoke(app, ["experiment", "yield", "--recipe", "magic", "--work", str(tmp_path / "w"),
                              "--out", str(tmp_path / "y.md")])
    assert res.exit_code != 0 and "unknown recipe" in res.output and "search-up-20" in res.output
    assert not (tmp_path / "w").exists()


def test_a_robot_without_a_committed_baseline_needs_one_or_a_seed_to_train(tmp_path):
    res = runner.invoke(app, ["experiment", "yield", "--robot", "m0609", "--work", str(tmp_path / "w"),
                              "--out", str(tmp_path / "y.md")])
    assert res.exit_code != 0 and "no baseline for 'm0609'" in res.output and "--baseline-seed" in res.output
    assert not (tmp_path / "w").exists()


def test_the_m0609_source_fleet_trains_a_baseline_and_pools_collisions_apart():
    from fleet.commands.experiment_yield import DEFAULT_SOURCE_FLEETS
    from pipelines.sim.fleet import load_fleet_config

    config = load_fleet_config(DEFAULT_SOURCE_FLEETS["m0609"])
    assert config.robot == "m0609" and {s.split for s in config.sessions} == {"train", "pool"}
    assert {u.role for u in config.units} == {"source"}


SOURCE_FLEET = """
fleet_seed = 5
robot = "ur5"
scale = 1.0
[[units]]
serial = "UR5-SRC-0009"
role = "source"
[[sessions]]
split = "pool"
scenario = "collision_session"
roles = ["source"]
tools_kg = [0.0]
minutes = 2.5
[[sessions]]
split = "train"
scenario = "collision_session"
roles = ["source"]
tools_kg = [0.0]
minutes = 1.5
"""


def test_tiny_yield_run_judges_every_unit_and_resumes_from_its_cache(tmp_path, transfer_data, monkeypatch):
    recipe = Recipe(name="tiny", summary="a test's job", job={"holdout_minutes": 0.6, "select_minutes": 0.5,
                                                                 "max_epochs": 1, "collision_ratio": 0.05})
    monkeypatch.setitem(yield_run.RECIPES, "tiny", recipe)
    (tmp_path / "source.toml").write_text(SOURCE_FLEET)
    out = tmp_path / "docs" / "yield.md"
    settings = YieldSettings(robot="ur5", baseline=transfer_data.baseline_dir, source_fleet=tmp_path / "source.toml",
                             tuning=1, held_out=1, recipes=("tiny",), work=tmp_path / "work", out=out,
                             gates=LENIENT, workers=1, upload_minutes=2.0, revisit_minutes=1.0,
                             command="fleet experiment yield (test)")
    messages: list[str] = []
    run_yield(settings, messages.append)
    data = json.loads(out.with_suffix(".json").read_text())
    results = [UnitResult.model_validate(r) for r in data["robots"]["ur5"]["results"]["tiny"]]
    assert [r.serial for r in results] == ["UR5-YLD-0001", "UR5-YLD-0002"]
    assert [r.held_out for r in results] == [False, True]
    for r in results:  # lenient gates: every job is accepted and its model scored on the revisit session
        assert r.accepted and r.error is None, r
        assert r.revisit is not None and r.revisit.hours == pytest.approx(1 / 60, rel=0.01)
        assert r.revisit_baseline is not None and r.events and r.events > 0
        assert (tmp_path / "work" / "jobs" / "tiny" / r.serial / "model.onnx").is_file()
        every = r.delay_classes[-1]  # the per-event delays add up to the gates' own DD and DF
        assert every.label == "all" and (every.events, every.missed) == (r.events, r.missed)
        assert every.dd_mean_ms == pytest.approx(r.dd_mean_ms)
        assert sum(c.events for c in r.delay_classes[:-1]) == r.events
    page = out.read_text()
    assert "`UR5-YLD-0001`" in page and "| tiny | held-out | 1/1 = 100 %" in page
    stamp = (tmp_path / "work" / "jobs" / "tiny" / "UR5-YLD-0001" / "unit.json").stat().st_mtime_ns
    messages.clear()
    run_yield(settings, messages.append)  # everything cached: no simulation, no job
    assert not any("simulating" in m or "to run" in m for m in messages), messages
    assert (tmp_path / "work" / "jobs" / "tiny" / "UR5-YLD-0001" / "unit.json").stat().st_mtime_ns == stamp
    strict = settings.model_copy(update={"gates": None})  # another spec: the jobs run again, now judged strictly
    run_yield(strict, messages.append)
    again = json.loads(out.with_suffix(".json").read_text())["robots"]["ur5"]["results"]["tiny"]
    assert any("2 job(s) to run" in m for m in messages)
    assert not any(r["accepted"] for r in again)  # 2 minutes of upload are no evidence for the default gates
    assert all("evidence.free_motion_minutes" in r["failed_checks"] for r in again)


def test_extra_baseline_seeds_train_once_on_the_source_fleets_training_split(tmp_path, monkeypatch):
    from pipelines.experiments import yield_experiment
    from pipelines.models.base import load_detector

    monkeypatch.setitem(yield_experiment.BASELINE_TRAINING, "max_epochs", 1)
    (tmp_path / "source.toml").write_text(SOURCE_FLEET)
    messages: list[str] = []
    folders = yield_experiment.seeded_baselines(tmp_path / "source.toml", (1, 2), tmp_path / "w", 1, messages.append)
    assert sorted(folders) == [1, 2] and not list((tmp_path / "w" / "baselines").glob("*.partial"))
    trained = json.loads((folders[1] / "train_config.json").read_text())
    pool = json.loads((tmp_path / "w" / "source_train" / "manifest.json").read_text())["recordings"]
    assert {r["split"] for r in pool} == {"train"} and len(trained["data"]) == len(pool)
    assert trained["config"]["seed"] == 1
    assert load_detector(folders[1]).type_name == "mnn"
    assert (folders[1] / "model.pt").read_bytes() != (folders[2] / "model.pt").read_bytes()
    messages.clear()
    assert yield_experiment.seeded_baselines(tmp_path / "source.toml", (1,), tmp_path / "w", 1,
                                             messages.append) == {1: folders[1]}
    assert messages == []  # nothing simulated or trained again


def test_a_later_run_keeps_the_runs_and_units_it_did_not_touch():
    from pipelines.experiments.yield_experiment import merge_entry

    old = _entry([_result("UR5-YLD-0001", True), _result("UR5-YLD-0002", False, ("detection.dd_mean_ms",))])
    new = _entry([_result("UR5-YLD-0002", True)])
    new["settings"] = {**new["settings"], "command": "fleet experiment yield --group held-out"}
    new["results"]["top-down-40"] = new["results"]["shipped"]
    new["recipes"]["top-down-40"] = {"name": "top-down-40", "summary": "new", "job": {}}
    merged = merge_entry(old, new)
    assert [r["serial"] for r in merged["results"]["shipped"]] == ["UR5-YLD-0001", "UR5-YLD-0002"]
    assert [r["accepted"] for r in merged["results"]["shipped"]] == [True, True]  # the newer result wins
    assert set(merged["recipes"]) == {"shipped", "top-down-40"}
    assert merged["runs_by"]["top-down-40"] == ["fleet experiment yield --group held-out"]
    assert merged["runs_by"]["shipped"] == ["fleet experiment yield --robot ur5",
                                            "fleet experiment yield --group held-out"]
    other = {**new, "baseline_sha256": "c" * 64}  # another baseline: nothing of the old entry is kept
    assert merge_entry(old, other)["results"].keys() == other["results"].keys()
    page = render_yield({"robots": {"ur5": merged}})
    assert "- top-down-40: `fleet experiment yield --group held-out`" in page
    assert "- shipped: `fleet experiment yield --robot ur5`; `fleet experiment yield --group held-out`" in page

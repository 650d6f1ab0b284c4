"""`fleet experiment real` on the shared real M0609 logs, reduced to the MOB recipes (skipped when absent)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines.experiments.real_run import RealResult

pytestmark = pytest.mark.real_data
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def real_page(shared_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, RealResult]:
    out = tmp_path_factory.mktemp("real") / "real.md"
    shutil.copy(REPO / "docs" / "real_transfer.json", out.parent / "real_transfer.json")  # its rows are copied
    env = {**os.environ, "PYTHONPATH": str(REPO), "FLEET_SHARED": str(shared_dir), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "fleet.cli", "experiment", "real", "--recipes",
                           "mob-budget,mob-paper", "--seeds", "1", "--out", str(out), "--work",
                           str(out.parent / "work")], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return out.read_text(), RealResult.model_validate(json.loads(out.with_suffix(".json").read_text()))


def test_the_page_states_command_tolerance_hashes_and_a_row_per_detector(real_page):
    page, result = real_page
    assert "fleet experiment real --seeds 1" in page and "Onset tolerance **200 ms**" in page
    assert all(d["sha256"] in page for d in result.data) and len(result.data) == 10
    assert page.count("| **MOB + friction") == 8  # two detectors, four operating points each
    assert "[real_transfer.md](real_transfer.md)" in page
    transfer = json.loads((REPO / "docs" / "real_transfer.json").read_text())
    assert f"at commit `{transfer['provenance']['commit']}`" in page  # the sim-to-real rows, with their origin
    assert all(f"| {row['label']} |" in page for row in transfer["rows"])


def test_the_default_mob_policy_keeps_its_false_alarm_budget_on_the_real_validation_logs(real_page):
    _, result = real_page
    by_name = {r.name: r.figures()[0] for r in result.recipes}
    budget, paper = by_name["mob-budget"].shipped, by_name["mob-paper"].shipped
    assert budget.events == paper.events == 277  # the README's count of logs 7-9
    assert budget.fpn_per_hour is not None and budget.fpn_per_hour <= 100.0
    assert paper.fpn_per_hour is not None and paper.fpn_per_hour > 1000.0  # the policy it replaces
    assert budget.missed < budget.events  # it still detects


def test_a_later_result_schema_is_refused(real_page):
    _, result = real_page
    with pytest.raises(ValueError, match="schema 3 is not 2"):
        RealResult.model_validate({**result.model_dump(mode="json"), "schema_version": 3})


def test_the_goal_section_sweeps_every_threshold(real_page):
    page, result = real_page
    assert "## The goal, at any threshold" in page and "at most 6 of 277 missed" in page
    for recipe in result.recipes:
        own = recipe.figures()[0]
        # the MOB's own threshold (0.5) is on the sweep's grid, so the sweep can only do as well or better
        assert own.fewest_missed.missed <= own.shipped.missed
        assert own.goal_df is None or own.goal_df.missed <= 6


def test_the_lead_is_compared_at_the_import_gain_and_a_fast_observer(real_page):
    page, result = real_page
    by_gain = {s.observer_gain: s for s in result.separability}
    assert sorted(by_gain) == [20.0, 100.0]
    assert by_gain[20.0].leads_found == result.label_lead_ms["validation"][0]  # the same rule, the same logs
    for sep in by_gain.values():
        assert sep.events == 277 and sep.pseudo_onsets > 100 and 0.0 < sep.chance_response < 1.0
        assert sep.separable[-1] > sep.separable[0]  # 300 ms after the switch more events stand out than at 0
    assert "| 100 /s |" in page

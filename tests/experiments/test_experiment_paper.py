"""The paper's numbers: complete for every table claimed, consistent, and equal to the reference text."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pipelines.experiments.paper import DATA_AMOUNTS, NETWORKS, TABLES, TEST_EVENTS_UNIT1, table

TOOLS = (0.0, 2.0, 3.3, 5.0)
GRID = {
    "III": (("FC", "1D CNN", "MNN"), ("",)),
    "IV": (("Ver 1", "Ver 2", "Ver 3", "Ver 4"), ("",)),
    "V": (("MNN", "MNN w/ CF", "1D CNN", "1D CNN w/ CF", "MOB", "MOB w/ CF"), ("",)),
    "VII": (("MNN w/o CF", "MNN w/ CF"), ("",)),
    "VIII": (("w/o FP handling", "CF", "Ensemble", "CF w/ Ensemble"), ("",)),
    "X": (("FC", "MNN", "1D CNN"), DATA_AMOUNTS),
}


@pytest.mark.parametrize("key", sorted(GRID))
def test_every_method_tool_and_setting_has_a_complete_row(key: str) -> None:
    methods, settings = GRID[key]
    paper = table(key)
    assert paper.methods() == list(methods)
    for method in methods:
        for setting in settings:
            for tool in (*TOOLS, None):
                row = paper.row(method, tool, setting)
                assert row is not None, (key, method, tool, setting)
                assert row.missed is not None and row.dd_ms is not None and row.fpn is not None
                assert row.free_minutes == (60.0 if tool is None else 15.0)
                assert (row.events is None) == (key == "VIII")
    assert len(paper.rows) == len(methods) * len(settings) * 5


def test_table_vi_has_three_networks_and_their_average_per_data_set() -> None:
    paper = table("VI")
    assert paper.methods() == ["Unit 1", "Unit 1, 2"]
    for method in ("Unit 1", "Unit 1, 2"):
        rows = [paper.row(method, None, n) for n in NETWORKS]
        assert all(r is not None and r.free_minutes == 60.0 for r in rows)
    avg = paper.row("Unit 1, 2", None, "avg")
    assert (avg.missed, avg.events, avg.dd_ms, avg.fpn) == (0.33, None, 11.5, 334.33)


def test_table_ix_has_precision_recall_f1_per_tool_method_and_threshold() -> None:
    paper = table("IX")
    for method in ("MNN", "1D CNN", "MOB"):
        for tool in TOOLS:
            for threshold in (0.5, 0.99):
                assert paper.sample_row(method, tool, threshold) is not None
    assert len(paper.sample_rows) == 3 * 4 * 2
    assert paper.extra == {"roc_auc_mnn_0": 0.9641, "roc_auc_mnn_2": 0.9694, "roc_auc_mnn_3.3": 0.9566,
                           "roc_auc_mnn_5": 0.9281}


@pytest.mark.parametrize("key", ["III", "IV", "V", "X"])
def test_per_tool_events_add_up_to_the_245_test_collisions(key: str) -> None:
    paper = table(key)
    for row in paper.rows:
        expected = 245 if row.tool_kg is None else TEST_EVENTS_UNIT1[row.tool_kg]
        assert row.events == expected, row


def test_transfer_test_set_has_259_collisions() -> None:
    rows = table("VII").rows
    per_tool = {r.tool_kg: r.events for r in rows if r.method == "MNN w/o CF"}
    assert per_tool == {0.0: 66, 2.0: 62, 3.3: 64, 5.0: 67, None: 259}


def test_fpn_per_hour_converts_the_paper_counts() -> None:
    iii = table("III")
    assert iii.row("MNN", None).fpn_per_hour == 54.0
    assert iii.row("MNN", 0.0).fpn_per_hour == 52.0  # 13 in 15 min
    assert table("VI").row("Unit 1", None, "avg").fpn_per_hour == pytest.approx(555.67)


def test_repeated_experiments_carry_the_same_numbers_across_tables() -> None:
    for tool in (*TOOLS, None):
        assert (table("IV").row("Ver 1", tool).dd_ms, table("IV").row("Ver 1", tool).fpn) == \
               (table("III").row("MNN", tool).dd_ms, table("III").row("MNN", tool).fpn)
        assert table("VIII").row("w/o FP handling", tool).dd_ms == table("V").row("MNN", tool).dd_ms
        assert table("VIII").row("CF", tool).fpn == table("V").row("MNN w/ CF", tool).fpn
    mnn_full = table("X").row("MNN", None, "100%")
    assert (mnn_full.missed, mnn_full.dd_ms, mnn_full.fpn) == (0.0, 12.7, 31.0)


def test_unknown_table_is_refused_with_the_known_keys() -> None:
    with pytest.raises(KeyError, match="known: III, IV"):
        table("XI")


# --- against the text of reference/003 ---------------------------------------------------------

_NUMBER = re.compile(r"^\d+(\.\d+)?$")
_FRACTION = re.compile(r"^(\d+)/(\d+)$")


def _section_numbers(text: str, key: str) -> list[float]:
    """All numbers of the data lines of 'TABLE <key>' in the paper text, in reading order."""
    lines = text.split("\n")
    start = lines.index(f"TABLE {key}")
    numbers: list[float] = []
    for line in lines[start + 2:]:
        if line.startswith("TABLE "):
            break
        if line.strip() and "\t" not in line:
            if numbers:
                break
            continue
        for token in (t.strip() for t in line.split("\t")):
            if m := _FRACTION.match(token):
                numbers += [float(m.group(1)), float(m.group(2))]
            elif _NUMBER.match(token):
                numbers.append(float(token))
    return numbers


def _expected_numbers(key: str) -> list[float]:
    paper = TABLES[key]
    if paper.sample_rows:
        return [v for r in paper.sample_rows for v in (r.precision, r.recall, r.f1)]
    out: list[float] = []
    for r in paper.rows:
        out += [float(r.setting)] if r.setting.isdigit() else []
        out += [r.missed] + ([float(r.events)] if r.events is not None else []) + [r.dd_ms, r.fpn]
    return out


@pytest.fixture(scope="module")
def paper_text(shared_dir: Path) -> str:
    found = sorted((shared_dir / "reference").glob("003_*.txt"))
    if not found:
        pytest.skip("reference/003 text not found in the shared folder")
    return found[0].read_text()


@pytest.mark.parametrize("key", sorted(TABLES))
def test_every_transcribed_number_matches_the_reference_text(paper_text: str, key: str) -> None:
    assert _section_numbers(paper_text, key) == _expected_numbers(key)

import json

import jsonschema
import pytest

from fleet.version_info import version_info
from pipelines.report.build import build_report
from pipelines.report.model import SCHEMA_PATH, ReportError, UnitReport, parse_report, report_schema, schema_text
from pipelines.report.render import render_unit, write_unit_report
from pipelines.report.verdict import VerdictError, parse_verdict


@pytest.fixture(scope="module")
def reports(unit_verdicts):
    env = version_info()
    return {serial: build_report(v, environment=env) for serial, v in unit_verdicts.items()}


def test_a_rejected_report_says_which_gate_failed_and_by_how_much_at_the_top(reports):
    r = reports["TGT-4"]
    assert r.headline.outcome == "rejected"
    assert r.headline.sentence.startswith("Unit TGT-4 was rejected by test-lenient: gate "
                                          "false_positives.fpn_per_hour_cf failed: the 95 % upper bound of the "
                                          "false-alarm rate with the continuous filter is ")
    assert "over the limit 10 /h (" in r.headline.sentence and "× the limit)" in r.headline.sentence
    [failed] = [g for g in r.gates if not g.passed]
    assert failed.name == "false_positives.fpn_per_hour_cf" and failed.bound > 10
    assert f"{failed.bound - 10:.3g} /h over the limit 10 /h" in r.headline.failures[0]
    html = render_unit(r)
    top = html.index('id="verdict"')
    assert top < html.index('id="identity"') < html.index('id="gates"')
    assert "false_positives.fpn_per_hour_cf failed" in html[top:html.index('id="identity"')]


def test_an_accepted_report_carries_the_evidence_rescored_from_the_exported_model(reports, unit_verdicts):
    r = reports["TGT-3"]
    assert r.headline.outcome == "accepted" and all(g.passed for g in r.gates) and not r.headline.failures
    assert r.headline.sentence.startswith("Unit TGT-3's model unit/TGT-3:1 was accepted: all 8 acceptance gates "
                                          "passed on ")
    ev = r.evidence
    assert ev.available and ev.scorer == "onnx" and ev.consistent, ev.note
    assert len(ev.delays_ms) == r.detection.detected and 1 <= len(ev.traces) <= 5
    assert all(len(t.probability) == len(t.label) == len(t.alarm) for t in ev.traces)
    assert ev.false_alarms.duration_s == pytest.approx(60.0) and len(ev.false_alarms.peak_probability_per_s) == 60
    assert len(ev.false_alarms.alarm_at_s) == r.detection.false_positives_cf
    assert [t.tool_kg for t in r.detection.per_tool] == [0.0, 2.0]
    assert [t.collision_ratio for t in r.line_search] == [0.025] and r.line_search[0].chosen
    p = r.provenance
    assert (p.collision_ratio, p.collision_ratio_how) == (0.025, "fixed at 0.025 by the job spec")
    assert p.gates_name == "test-lenient" and p.gates_schema_version == 1 and len(p.gates_sha256) == 64
    assert set(p.dataset_sha256) == {"target/train", "target/holdout", "source/train", "source/holdout"}
    assert r.environment["commit"] and r.environment["torch"] and r.install.version == 1


def test_a_rejected_job_is_rescored_with_its_torch_detector(reports):
    ev = reports["TGT-4"].evidence
    assert ev.available and ev.scorer == "torch" and ev.consistent, ev.note


def test_a_dragging_joint_is_flagged_in_the_headline_and_the_health_table(reports):
    r = reports["TGT-9"]
    assert r.headline.outcome == "accepted" and r.headline.health_flagged
    assert [j.joint for j in r.health.joints if j.flagged] == [3]
    assert "Unit health is flagged for a person to check: joint 3 (Coulomb friction" in r.headline.sentence
    assert not reports["TGT-3"].headline.health_flagged
    html = render_unit(r)
    assert html.count("<svg") == 4  # delays, traces, false alarms, health (one r_col tried: no search plot)
    assert 'class="flagged"' in html


def test_the_report_json_validates_against_the_committed_schema_and_round_trips(reports, tmp_path):
    assert SCHEMA_PATH.read_text() == schema_text(), "regenerate with: python -m pipelines.report.model"
    for serial, report in reports.items():
        _, path = write_unit_report(report, tmp_path / serial)
        data = json.loads(path.read_text())
        jsonschema.validate(data, report_schema())
        assert parse_report(data) == report
        assert UnitReport.model_validate_json(path.read_text()) == report


@pytest.mark.parametrize("version", [0, 2, None])
def test_a_report_of_another_schema_version_is_refused_clearly(reports, version):
    data = reports["TGT-3"].model_dump(mode="json") | {"schema_version": version}
    with pytest.raises(ReportError, match=f"unit report schema_version {version!r} is not supported "
                                          r"\(this version reads 1\); rebuild it with `fleet report`"):
        parse_report(data, "report.json")


def test_a_verdict_of_another_schema_version_is_refused_clearly(unit_verdicts):
    data = unit_verdicts["TGT-3"].model_dump(mode="json") | {"schema_version": 7}
    with pytest.raises(VerdictError, match=r"unit verdict schema_version 7 is not supported \(this version reads 1\)"):
        parse_verdict(data, "verdict.json")


def test_the_page_is_self_contained_and_escapes_what_it_shows(reports):
    r = reports["TGT-3"].model_copy(deep=True)
    r.unit.station = "<script>alert(1)</script>"
    html = render_unit(r)
    assert "<script>alert(1)</script>" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    assert "http://" not in html.replace("http://www.w3.org", "") and "https://" not in html
    assert "@page { size: A4" in html

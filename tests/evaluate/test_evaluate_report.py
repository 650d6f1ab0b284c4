"""The DetectionReport contract: JSON round trip, versioning, table rendering and public API."""

import inspect
import json

import numpy as np
import pytest
from rich.console import Console

import pipelines.evaluate as evaluate
from pipelines.evaluate import DetectionReport, EvaluationInputError, evaluate_many, render_report


def two_tool_report() -> DetectionReport:
    p = np.zeros(3000, np.float32)
    y = np.zeros(3000, bool)
    y[1000:1200] = True
    p[1013:1100] = 1.0
    p[2500:2510] = 0.995
    return evaluate_many([(p, y, 0.0), (p, y, 3.3)], cf_ms=3)


def test_report_json_round_trip_keeps_per_tool_keys_as_masses():
    report = two_tool_report()
    text = report.model_dump_json()
    data = json.loads(text)
    assert sorted(data["per_tool"]) == ["0.0", "3.3"]
    assert data["detection_delay_ms"] == {"mean": 15.0, "median": 15.0, "p95": 15.0, "max": 15.0}
    assert (data["events"], data["missed"], data["false_positives"]) == (2, 0, 2)
    back = DetectionReport.from_json(text)
    assert back == report
    assert sorted(back.per_tool) == [0.0, 3.3]


def test_unknown_schema_version_is_refused_with_a_reason():
    data = json.loads(two_tool_report().model_dump_json())
    data["schema_version"] = 2
    with pytest.raises(EvaluationInputError, match="not a DetectionReport v1: schema_version"):
        DetectionReport.from_json(json.dumps(data))
    with pytest.raises(EvaluationInputError, match="not a DetectionReport v1"):
        DetectionReport.from_json("{")


def test_render_report_has_a_column_per_tool_and_the_contract_rows():
    table = render_report(two_tool_report())
    assert [c.header for c in table.columns] == ["metric", "all", "tool 0 kg", "tool 3.3 kg"]
    console = Console(width=200, record=True)
    console.print(table)
    text = console.export_text()
    for needle in ("missed (DF)", "0 / 2", "DD mean / median / p95 (ms)", "15.0 / 15.0 / 15.0",
                   "FPn per hour", "precision / recall / F1 @ 0.99", "ROC-AUC / PR-AUC", "CF 3 ms"):
        assert needle in text


def test_render_report_shows_missing_values_as_a_dash():
    r = evaluate_many([(np.zeros(10, np.float32), np.zeros(10, bool), 0.0)])
    console = Console(width=200, record=True)
    console.print(render_report(r))
    assert "— / — / —" in console.export_text()


def test_public_api_is_explicit_and_documented():
    assert sorted(evaluate.__all__) == sorted(set(evaluate.__all__))
    for name in evaluate.__all__:
        obj = getattr(evaluate, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert inspect.getdoc(obj), name

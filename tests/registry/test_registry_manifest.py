"""Manifest contract: validation, schema versions, canonical signing payload, committed JSON Schema."""

from __future__ import annotations

import json
from collections.abc import Callable
from datetime import UTC, datetime

import pytest
from hypothesis import given
from hypothesis import strategies as st

from registry.errors import ManifestError, UnknownSchemaVersionError
from registry.manifest import (
    SCHEMA_DIR,
    Manifest,
    json_schemas,
    load_manifest,
    load_manifest_extra,
    manifest_json,
    signing_payload,
)

Fields = Callable[..., dict[str, object]]

def test_a_full_manifest_loads_and_normalizes_time_to_utc(manifest_fields: Fields) -> None:
    manifest = load_manifest(json.dumps(manifest_fields()))
    assert manifest.ref == "unit/UR5-0042:3"
    assert manifest.created_at == datetime(2025, 3, 1, 11, 0, tzinfo=UTC)
    assert manifest.hyperparameters.r_col == 0.025


@pytest.mark.parametrize("version", [3, 0, 99, "1", True])
def test_unknown_schema_version_is_refused_with_a_specific_error(version: object,
                                                                manifest_fields: Fields) -> None:
    with pytest.raises(UnknownSchemaVersionError, match=f"schema_version {version!r}.*it reads 1, 2"):
        load_manifest(manifest_fields(schema_version=version))


def test_unknown_schema_version_of_an_extra_manifest_is_refused() -> None:
    with pytest.raises(UnknownSchemaVersionError, match="extra manifest has schema_version 3"):
        load_manifest_extra({"schema_version": 3, "metrics": {}})


def test_a_version_1_manifest_keeps_the_signing_payload_it_was_signed_with(manifest_fields: Fields) -> None:
    """Manifests signed before the artifact contract existed must still verify: no new key in the payload."""
    manifest = load_manifest(manifest_fields())
    assert manifest.schema_version == 1 and manifest.contract is None
    assert b'"contract"' not in signing_payload(manifest)


def test_missing_schema_version_is_refused(manifest_fields: Fields) -> None:
    data = manifest_fields()
    del data["schema_version"]
    with pytest.raises(ManifestError, match="manifest has no schema_version"):
        load_manifest(data)


@pytest.mark.parametrize("changes, fragment", [
    ({"kind": "unit", "serial": None}, "needs the unit's serial"),
    ({"name": "unit/OTHER"}, "must be named 'unit/UR5-0042'"),
    ({"kind": "baseline"}, "a baseline model has no unit serial"),
    ({"artifact": {"sha256": "xyz", "size": 1}}, "artifact.sha256"),
    ({"hyperparameters": {"r_col": 1.5}}, "hyperparameters.r_col"),
    ({"metrics": {"dd_mean_ms": float("nan")}}, "finite numbers only"),
    ({"lr": 1e-5}, "lr: is not a known manifest field"),
    ({"datasets": [{"name": "a", "sha256": "ab" * 32}, {"name": "a", "sha256": "ab" * 32}]}, "repeated: a"),
])
def test_invalid_manifests_name_the_field(changes: dict[str, object], fragment: str,
                                         manifest_fields: Fields) -> None:
    with pytest.raises(ManifestError, match=fragment.replace("(", r"\(")):
        load_manifest(manifest_fields(**changes))


def test_not_json_is_a_manifest_error() -> None:
    with pytest.raises(ManifestError, match="not valid JSON"):
        load_manifest("{not json")
    with pytest.raises(ManifestError, match="must be a JSON object"):
        load_manifest("[1, 2]")


json_leaf = st.none() | st.booleans() | st.integers(-10**9, 10**9) | st.floats(allow_nan=False,
                                                                                  allow_infinity=False)
json_values = st.recursive(json_leaf, lambda kids: st.lists(kids, max_size=3)
                           | st.dictionaries(st.text(min_size=1, max_size=8), kids, max_size=3), max_leaves=8)


@given(metrics=st.dictionaries(st.text(min_size=1, max_size=12), json_values, max_size=5),
       r_col=st.floats(min_value=1e-6, max_value=1.0), seed=st.integers(0, 2**63 - 1))
def test_manifest_json_round_trip_keeps_the_signing_payload(
    metrics: dict[str, object], r_col: float, seed: int, manifest_fields: Fields
) -> None:
    manifest = load_manifest(manifest_fields(metrics=metrics, hyperparameters={"r_col": r_col, "seed": seed}))
    again = load_manifest(manifest_json(manifest))
    assert again == manifest
    assert signing_payload(again) == signing_payload(manifest)


def test_signing_payload_changes_with_any_field_and_ignores_the_signature(manifest_fields: Fields) -> None:
    manifest = load_manifest(manifest_fields())
    payload = signing_payload(manifest)
    assert signing_payload(manifest.model_copy(update={"version": 4})) != payload
    signed = load_manifest(manifest_fields(signature={"key_id": "0" * 16, "value": "AAAA"}))
    assert signing_payload(signed) == payload


def test_committed_json_schemas_match_the_models() -> None:
    """Regenerate with `python -m registry.manifest` after changing a manifest model."""
    for filename, schema in json_schemas().items():
        committed = json.loads((SCHEMA_DIR / filename).read_text(encoding="utf-8"))
        assert committed == schema, f"{filename} is stale: run python -m registry.manifest"
    assert Manifest.model_json_schema()["properties"]["schema_version"]["enum"] == [1, 2]

"""Reference parsing: `NAME`, `NAME@ALIAS`, `NAME:VERSION` (property-based and examples)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from registry.errors import InvalidReferenceError
from registry.refs import ALIAS_PATTERN, NAME_PATTERN, ModelRef, parse_alias_ref, parse_ref

names = st.from_regex(rf"\A{NAME_PATTERN}\Z", fullmatch=True).filter(lambda s: len(s) <= 128)
aliases = st.from_regex(rf"\A{ALIAS_PATTERN}\Z", fullmatch=True).filter(lambda s: len(s) <= 64)
versions = st.integers(min_value=1, max_value=10**12)


@given(name=names)
def test_plain_name_round_trips(name: str) -> None:
    assert parse_ref(name) == ModelRef(name)
    assert str(parse_ref(name)) == name


@given(name=names, alias=aliases)
def test_alias_reference_round_trips(name: str, alias: str) -> None:
    ref = parse_ref(f"{name}@{alias}")
    assert (ref.name, ref.alias, ref.version) == (name, alias, None)
    assert str(ref) == f"{name}@{alias}"


@given(name=names, version=versions)
def test_version_reference_round_trips(name: str, version: int) -> None:
    ref = parse_ref(f"{name}:{version}")
    assert (ref.name, ref.alias, ref.version) == (name, None, version)
    assert parse_ref(str(ref)) == ref


@given(text=st.text(max_size=80))
def test_any_text_parses_or_raises_our_error(text: str) -> None:
    try:
        ref = parse_ref(text)
    except InvalidReferenceError as exc:
        assert str(exc)
    else:
        assert parse_ref(str(ref)) == ref


@pytest.mark.parametrize("text, expected", [
    ("mnn-ur5", ModelRef("mnn-ur5")),
    ("unit/UR5-0042@installed", ModelRef("unit/UR5-0042", alias="installed")),
    ("unit/UR5-0042:12", ModelRef("unit/UR5-0042", version=12)),
    ("  mnn-ur5@production ", ModelRef("mnn-ur5", alias="production")),
])
def test_examples(text: str, expected: ModelRef) -> None:
    assert parse_ref(text) == expected


@pytest.mark.parametrize("text, fragment", [
    ("", "empty"),
    ("mnn-ur5:0", "positive integer"),
    ("mnn-ur5:v3", "positive integer"),
    ("mnn-ur5@prod@x", "one '@' or ':'"),
    ("mnn-ur5@1prod", "alias '1prod' is not valid"),
    ("unit//SN", "not valid"),
    ("/abs", "not valid"),
    ("mnn ur5", "not valid"),
    ("mnn-ur5@", "alias is empty"),
    ("x" * 129, "at most 128"),
])
def test_malformed_references_are_refused_with_reason(text: str, fragment: str) -> None:
    with pytest.raises(InvalidReferenceError, match=fragment.replace("(", r"\(")):
        parse_ref(text)


def test_rollback_needs_an_alias() -> None:
    with pytest.raises(InvalidReferenceError, match="expected NAME@ALIAS"):
        parse_alias_ref("mnn-ur5:3")
    assert parse_alias_ref("mnn-ur5@production").alias == "production"

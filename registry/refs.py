"""Model references: `NAME` (latest version), `NAME@ALIAS` and `NAME:VERSION`.

Names are slash-separated segments such as `mnn-ur5` (a baseline per robot model and product line)
or `unit/UR5-0042` (one unit's fine-tuned model). Aliases are single words such as `production`,
`candidate` or `installed`. Versions are positive integers, monotonic per name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from registry.errors import InvalidReferenceError

MAX_NAME_LENGTH = 128
MAX_ALIAS_LENGTH = 64
_SEGMENT = r"[A-Za-z0-9][A-Za-z0-9._-]*"
NAME_PATTERN = rf"{_SEGMENT}(?:/{_SEGMENT})*"
ALIAS_PATTERN = r"[a-z][a-z0-9_-]*"
_NAME_RE = re.compile(NAME_PATTERN)
_ALIAS_RE = re.compile(ALIAS_PATTERN)
_VERSION_RE = re.compile(r"[1-9][0-9]{0,17}")
UNIT_PREFIX = "unit/"


def check_name(name: str) -> str:
    """Return `name` if it is a valid model name, else raise InvalidReferenceError saying why."""
    if not isinstance(name, str) or not name:
        raise InvalidReferenceError("model name is empty")
    if len(name) > MAX_NAME_LENGTH:
        raise InvalidReferenceError(f"model name is {len(name)} characters long (at most {MAX_NAME_LENGTH})")
    if not _NAME_RE.fullmatch(name):
        raise InvalidReferenceError(
            f"model name {name!r} is not valid: use segments of letters, digits, '.', '_' or '-' "
            "separated by '/', each starting with a letter or digit (e.g. 'mnn-ur5', 'unit/UR5-0042')"
        )
    return name


def check_alias(alias: str) -> str:
    """Return `alias` if it is a valid alias name, else raise InvalidReferenceError saying why."""
    if not isinstance(alias, str) or not alias:
        raise InvalidReferenceError("alias is empty")
    if alias != alias.lower() and _ALIAS_RE.fullmatch(alias.lower()):
        raise InvalidReferenceError(f"aliases are lower-case, so that 'Production' and 'production' cannot "
                                    f"both exist: use {alias.lower()!r}, not {alias!r}")
    if len(alias) > MAX_ALIAS_LENGTH or not _ALIAS_RE.fullmatch(alias):
        raise InvalidReferenceError(
            f"alias {alias!r} is not valid: a lower-case letter, then lower-case letters, digits, '_' or '-' "
            f"(at most {MAX_ALIAS_LENGTH} characters; e.g. 'production', 'candidate')"
        )
    return alias


def unit_model_name(serial: str) -> str:
    """Return the model name of one unit's fine-tuned model: `unit/<serial>`."""
    return check_name(UNIT_PREFIX + serial)


@dataclass(frozen=True)
class ModelRef:
    """A parsed reference: a name plus at most one of an alias or a version."""

    name: str
    alias: str | None = None
    version: int | None = None

    def __post_init__(self) -> None:
        check_name(self.name)
        if self.alias is not None and self.version is not None:
            raise InvalidReferenceError("a reference names an alias or a version, not both")
        if self.alias is not None:
            check_alias(self.alias)
        if self.version is not None and (isinstance(self.version, bool) or self.version < 1):
            raise InvalidReferenceError(f"version must be a positive integer, not {self.version!r}")

    def __str__(self) -> str:
        if self.alias is not None:
            return f"{self.name}@{self.alias}"
        if self.version is not None:
            return f"{self.name}:{self.version}"
        return self.name


def parse_ref(text: str) -> ModelRef:
    """Parse `NAME`, `NAME@ALIAS` or `NAME:VERSION` into a ModelRef; InvalidReferenceError if malformed."""
    if not isinstance(text, str):
        raise InvalidReferenceError(f"a model reference is text, not {type(text).__name__}")
    text = text.strip()
    if text.count("@") + text.count(":") > 1:
        raise InvalidReferenceError(
            f"reference {text!r} is not valid: use NAME, NAME@ALIAS or NAME:VERSION (one '@' or ':')"
        )
    if "@" in text:
        name, alias = text.split("@")
        return ModelRef(name=check_name(name), alias=check_alias(alias))
    if ":" in text:
        name, version = text.split(":")
        if not _VERSION_RE.fullmatch(version):
            raise InvalidReferenceError(
                f"reference {text!r} is not valid: the version after ':' must be a positive integer"
            )
        return ModelRef(name=check_name(name), version=int(version))
    return ModelRef(name=check_name(text))


def parse_alias_ref(text: str) -> ModelRef:
    """Parse a `NAME@ALIAS` reference, refusing forms without an alias (for rollback/history)."""
    ref = parse_ref(text)
    if ref.alias is None:
        raise InvalidReferenceError(f"expected NAME@ALIAS (e.g. 'mnn-ur5@production'), got {text!r}")
    return ref

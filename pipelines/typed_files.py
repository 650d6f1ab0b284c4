"""Shared pieces of reading typed files: the first pydantic error in words, and a checked TOML read."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError


def first_error(exc: ValidationError, where_default: str = "") -> tuple[str, str]:
    """Return (dotted location, message) of the first validation error (location `where_default` if empty)."""
    err = exc.errors()[0]
    return ".".join(map(str, err["loc"])) or where_default, err["msg"]


def read_toml(path: Path, what: str, error: type[ValueError]) -> dict[str, Any]:
    """Return the TOML table in `path`; raise `error` saying 'no such <what>' or 'not valid TOML'."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None

"""User errors on the `fleet` command line: one line on stderr that names the input, and exit 2.

Every verb reports a mistake the user can fix (a bad option value, a missing or broken file) the
same way: `error: <what was wrong with which input, and what would be valid>`, exit status 2, no
traceback. Option values are checked while the command line is parsed (the callbacks below), so
nothing runs and nothing is written when one is out of range.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

EXIT_USER_ERROR = 2


def one_line(text: str) -> str:
    """Return `text` with every run of whitespace (newlines included) folded into one space."""
    return " ".join(str(text).split())


def fail(message: str) -> typer.Exit:
    """Print `error: message` as one line on stderr; return the exit-2 exception to raise."""
    typer.secho("error:", fg="red", bold=True, err=True, nl=False)
    typer.echo(f" {one_line(message)}", err=True)
    return typer.Exit(code=EXIT_USER_ERROR)


@contextmanager
def user_errors(*kinds: type[Exception]) -> Iterator[None]:
    """Turn the listed exception types, raised in the block, into `fail(str(exc))` (exit 2)."""
    try:
        yield
    except kinds as exc:
        raise fail(str(exc)) from None


@contextmanager
def discard_if_failed(folder: Path) -> Iterator[None]:
    """Remove `folder` when the block raises, if the block created it and wrote no file into it.

    A job that fails before it writes anything then leaves no empty output folder behind; what a
    job did write (a verdict, its log) stays as evidence, and a folder that existed before the
    block (the user's) is never touched.
    """
    existed = folder.exists()
    try:
        yield
    except BaseException:
        if not existed and folder.is_dir() and not any(p.is_file() for p in folder.rglob("*")):
            shutil.rmtree(folder, ignore_errors=True)
        raise


def _bounds_text(low: float | None, high: float | None, low_open: bool) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low:g}, {high:g}]"
    if low is not None:
        return f"{'>' if low_open else '≥'} {low:g}"
    return f"≤ {high:g}" if high is not None else "finite"


def finite(low: float | None = None, high: float | None = None, *,
           low_open: bool = False) -> Callable[[float | None], float | None]:
    """Return an option callback that accepts only finite numbers within [low, high] (or (low, high])."""
    wanted = _bounds_text(low, high, low_open)

    def check(value: float | None) -> float | None:
        if value is None:
            return value
        too_low = low is not None and (value <= low if low_open else value < low)
        too_high = high is not None and value > high
        if not math.isfinite(value) or too_low or too_high:
            raise typer.BadParameter(f"must be a finite number {wanted}, got {value:g}")
        return value

    return check


def non_empty(value: str | None) -> str | None:
    """Option callback: refuse an empty or blank text value (a serial, a name)."""
    if value is not None and not value.strip():
        raise typer.BadParameter(f"must not be empty, got {value!r}")
    return value

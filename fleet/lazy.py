"""A typer group whose verbs are imported when they run, so `fleet --help` never loads torch.

Each verb is named by `"module:attribute"` (a `typer.Typer` sub-app or a command function) and a
one-line summary. Listing the verbs (the group's help page, shell completion of verb names) uses
the summaries; resolving a verb to run it or to print its own help imports its module then.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

from fleet.errors import fail


@dataclass(frozen=True)
class LazyVerb:
    """Where a verb lives (`module:attribute`) and the summary shown in the verb list."""

    target: str
    summary: str


def load_verb(name: str, verb: LazyVerb) -> Any:
    """Import a verb's module and return its command as a click command named `name`."""
    module_name, _, attribute = verb.target.partition(":")
    obj = getattr(importlib.import_module(module_name), attribute)
    if isinstance(obj, typer.Typer):
        command = typer.main.get_command(obj)
    else:
        single = typer.Typer(add_completion=False)
        single.command(name)(obj)
        command = typer.main.get_command(single)
    command.name = name
    plain_types(command)
    return command


_PYTHON_TYPES = {"str": "TEXT", "int": "INTEGER", "float": "FLOAT", "bool": ""}


def plain_type(label: str | None) -> str | None:
    """Turn typer's Python-type label (`<list[Path]>`, `<float>`, `<bool>`) into click's (PATH, FLOAT, none)."""
    if not label or not (label.startswith("<") and label.endswith(">")):
        return label
    inner = label[1:-1]
    listed = re.fullmatch(r"list\[(.*)\]", inner)
    inner = listed.group(1) if listed else inner
    if "|" in inner:
        return f"[{inner}]"
    return _PYTHON_TYPES.get(inner, inner.upper())


def _plain_param(param: Any) -> Any:
    if not getattr(param, "_plain_type", False):
        original = param.display_type_rich
        param.display_type_rich = lambda ctx: plain_type(original(ctx))
        param._plain_type = True
    return param


def plain_types(command: Any) -> None:
    """Make `command`'s help (and its sub-commands') show click-style types instead of Python's.

    The help option and the completion options are made as the help is printed, so the
    command's `get_params` is wrapped rather than its parameter list edited once.
    """
    get_params = command.get_params
    command.get_params = lambda ctx: [_plain_param(p) for p in get_params(ctx)]
    for sub in getattr(command, "commands", {}).values():
        plain_types(sub)


def is_usage_error(error: BaseException) -> bool:
    """True for a command-line mistake (click's UsageError family, exit status 2), not for the help
    page that a verb called without arguments shows (typer's public API exports neither class)."""
    return (isinstance(error, typer.TyperException) and getattr(error, "exit_code", None) == 2
            and hasattr(error, "ctx") and type(error).__name__ != "NoArgsIsHelpError")


def usage_error_line(error: Any) -> typer.Exit:
    """Report a command-line mistake (bad option value, unknown option) as one line; exit 2."""
    where = f"{error.ctx.command_path}: " if error.ctx is not None else ""
    hint = f" (see '{error.ctx.command_path} --help')" if error.ctx is not None else ""
    return fail(f"{where}{error.format_message()}{hint}")


class LazyGroup(TyperGroup):
    """A TyperGroup that resolves the verbs in `verbs` only when one is invoked or asked for help."""

    verbs: Mapping[str, LazyVerb] = {}

    def __init__(self, **attrs: Any) -> None:
        super().__init__(**attrs)
        self._loaded: dict[str, Any] = {}
        self._listing = False
        plain_types(self)

    def make_context(self, info_name: str | None, args: list[str], parent: Any = None, **extra: Any) -> Any:
        """Parse the group's own options; a mistake in them is one line on stderr and exit 2."""
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except typer.TyperException as exc:
            if not is_usage_error(exc):
                raise
            raise usage_error_line(exc) from None

    def invoke(self, ctx: Any) -> Any:
        """Run the chosen verb; a usage mistake anywhere below is one line on stderr and exit 2."""
        try:
            return super().invoke(ctx)
        except typer.TyperException as exc:
            if not is_usage_error(exc):
                raise
            raise usage_error_line(exc) from None

    def list_commands(self, ctx: Any) -> list[str]:
        """Return the eager commands, then the lazy verbs, in declaration order."""
        return [*super().list_commands(ctx), *(n for n in self.verbs if n not in self.commands)]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        """Return the named command: a summary stand-in while listing, else the imported command."""
        eager = super().get_command(ctx, cmd_name)
        if eager is not None or cmd_name not in self.verbs:
            return eager
        if self._listing:
            return TyperCommand(name=cmd_name, help=self.verbs[cmd_name].summary, callback=None)
        if cmd_name not in self._loaded:
            self._loaded[cmd_name] = load_verb(cmd_name, self.verbs[cmd_name])
        return self._loaded[cmd_name]

    @contextmanager
    def _summaries_only(self) -> Iterator[None]:
        self._listing = True
        try:
            yield
        finally:
            self._listing = False

    def format_help(self, ctx: Any, formatter: Any) -> None:
        """Print the group's help with each verb's summary, importing no verb."""
        with self._summaries_only():
            super().format_help(ctx, formatter)

    def shell_complete(self, ctx: Any, incomplete: str) -> list[Any]:
        """Complete verb names from the summaries, importing no verb."""
        with self._summaries_only():
            return super().shell_complete(ctx, incomplete)

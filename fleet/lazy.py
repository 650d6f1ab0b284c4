"""A typer group whose verbs are imported when they run, so `fleet --help` never loads torch.

Each verb is named by `"module:attribute"` (a `typer.Typer` sub-app or a command function) and a
one-line summary. Listing the verbs (the group's help page, shell completion of verb names) uses
the summaries; resolving a verb to run it or to print its own help imports its module then.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup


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
        single = typer.Typer()
        single.command(name)(obj)
        command = typer.main.get_command(single)
    command.name = name
    return command


class LazyGroup(TyperGroup):
    """A TyperGroup that resolves the verbs in `verbs` only when one is invoked or asked for help."""

    verbs: Mapping[str, LazyVerb] = {}

    def __init__(self, **attrs: Any) -> None:
        super().__init__(**attrs)
        self._loaded: dict[str, Any] = {}
        self._listing = False

    def list_commands(self, ctx: typer.Context) -> list[str]:
        """Return the eager commands, then the lazy verbs, in declaration order."""
        return [*super().list_commands(ctx), *(n for n in self.verbs if n not in self.commands)]

    def get_command(self, ctx: typer.Context, cmd_name: str) -> Any:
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

    def format_help(self, ctx: typer.Context, formatter: Any) -> None:
        """Print the group's help with each verb's summary, importing no verb."""
        with self._summaries_only():
            super().format_help(ctx, formatter)

    def shell_complete(self, ctx: typer.Context, incomplete: str) -> list[Any]:
        """Complete verb names from the summaries, importing no verb."""
        with self._summaries_only():
            return super().shell_complete(ctx, incomplete)

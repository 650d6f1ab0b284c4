"""`fleet registry …`: the quality engineer's command line for the model registry.

Every command prints rich tables for people and, with `--json`, one JSON document on stdout for
scripts. Exit codes: 0 success, 1 a registry error (message on stderr; with --json also
`{"ok": false, "error": …}` on stdout), 2 a usage error, 3 `verify` found problems.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, ParamSpec, TypeVar

import typer
from pydantic import BaseModel

from registry import render
from registry.api import Registry, default_actor
from registry.errors import ManifestError, RegistryError
from registry.home import registry_root, resolve_home
from registry.manifest import ManifestExtra, json_schemas, load_manifest_extra
from registry.refs import parse_alias_ref, parse_ref

EXIT_ERROR = 1
EXIT_VERIFY_FAILED = 3

registry_app = typer.Typer(
    name="registry",
    help="Versioned, signed ONNX models: publish, promote, roll back, verify, export.",
    no_args_is_help=True,
    add_completion=False,
)

P = ParamSpec("P")
R = TypeVar("R")

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON document on stdout for scripts.")]
ActorOpt = Annotated[str | None, typer.Option("--actor", help="Who, for the audit log (default: OS user).")]
ReasonOpt = Annotated[str, typer.Option("--reason", "-m", help="Why, for the audit log.")]
HomeOpt = Annotated[Path | None, typer.Option(
    "--home", help="Fleet state directory (also accepted before the command; FLEET_HOME otherwise).")]


class Kind(StrEnum):
    """The kind of model being published."""

    baseline = "baseline"
    unit = "unit"


@dataclass
class _State:
    home: Path | None = None


def _emit(payload: Any) -> None:
    """Print a JSON document (pydantic models and paths included) on stdout."""
    if isinstance(payload, BaseModel):
        payload = payload.model_dump(mode="json")
    typer.echo(json.dumps(payload, indent=2, default=str))


def _handles_errors(command: Callable[P, R]) -> Callable[P, R]:
    """Turn a RegistryError into a one-line message (and a JSON error with --json) and exit code 1."""

    @functools.wraps(command)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return command(*args, **kwargs)
        except RegistryError as exc:
            if kwargs.get("json_out"):
                _emit({"ok": False, "error": {"type": type(exc).__name__, "message": str(exc)}})
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(EXIT_ERROR) from None

    return wrapper


def _open(ctx: typer.Context, home: Path | None, *, create: bool = False) -> Registry:
    """Open the registry `--home` names (after or before the command); only keygen may create one."""
    state = ctx.ensure_object(_State)
    return Registry(registry_root(resolve_home(home if home is not None else state.home)), create=create)


@registry_app.callback()
def main(
    ctx: typer.Context,
    home: Annotated[Path | None, typer.Option(
        "--home", envvar="FLEET_HOME", help="Fleet state directory (the registry is HOME/registry).")] = None,
) -> None:
    """Versioned, signed ONNX models with lineage, aliases and an audit log."""
    ctx.ensure_object(_State).home = home


@registry_app.command()
@_handles_errors
def keygen(ctx: typer.Context, force: Annotated[bool, typer.Option(
        "--force", help="Replace an existing key (old public keys stay trusted).")] = False,
        actor: ActorOpt = None, json_out: JsonOpt = False, home: HomeOpt = None) -> None:
    """Generate the registry's Ed25519 signing key pair (this creates the registry)."""
    with _open(ctx, home, create=True) as reg:
        info = reg.keygen(force=force, actor=actor)
    if json_out:
        _emit({"key_id": info.key_id, "public_key": info.public_key_path,
               "private_key": info.private_key_path, "replaced_key_id": info.replaced_key_id})
        return
    typer.echo(f"Signing key {info.key_id} written to {info.private_key_path} (keep it private).")
    typer.echo(f"Public key for units: {info.public_key_path}")
    if info.replaced_key_id:
        typer.echo(f"Replaced key {info.replaced_key_id}; models it signed still verify.")


def _read_extra(path: Path | None) -> ManifestExtra | None:
    """Read `--manifest extra.json`; ManifestError that names the file if it is missing or invalid."""
    if path is None:
        return None
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ManifestError(f"cannot read extra manifest {path}: {exc.strerror}") from None
    try:
        return load_manifest_extra(text)
    except ManifestError as exc:
        raise type(exc)(f"{path}: {exc}") from None


@registry_app.command()
@_handles_errors
def publish(
    ctx: typer.Context,
    file: Annotated[Path, typer.Argument(help="The ONNX model file.", exists=True, dir_okay=False)],
    name: Annotated[str, typer.Option("--name", help="Model name, e.g. mnn-ur5 or unit/SN.")],
    kind: Annotated[Kind, typer.Option("--kind", help="baseline or unit.")],
    serial: Annotated[str | None, typer.Option("--serial", help="Unit serial (unit models).")] = None,
    manifest: Annotated[Path | None, typer.Option(
        "--manifest", help="JSON of training-side fields: parent, datasets, hyperparameters, metrics, gate.",
        dir_okay=False)] = None,
    actor: ActorOpt = None, json_out: JsonOpt = False, home: HomeOpt = None,
) -> None:
    """Publish an ONNX model file as the next version of NAME, signed (refused unless it is a loadable
    single-file ONNX whose metadata matches its manifest)."""
    extra = _read_extra(manifest)
    with _open(ctx, home) as reg:
        published = reg.publish(file, name=name, kind=kind.value, serial=serial, extra=extra, actor=actor)
    if json_out:
        _emit(published)
        return
    key = published.signature.key_id if published.signature else "—"
    typer.echo(f"Published {published.ref}: sha256 {published.artifact.sha256}, "
               f"{published.artifact.size} bytes, signed with key {key}")


@registry_app.command("list")
@_handles_errors
def list_(ctx: typer.Context, prefix: Annotated[str | None, typer.Argument(
        help="Only names starting with this, e.g. 'unit/'.")] = None, json_out: JsonOpt = False,
        home: HomeOpt = None) -> None:
    """List every published model version with its aliases."""
    with _open(ctx, home) as reg:
        models = reg.list_models(prefix)
    if json_out:
        _emit([m.model_dump(mode="json") for m in models])
        return
    render.console().print(render.model_table(models))


@registry_app.command()
@_handles_errors
def show(ctx: typer.Context, ref: Annotated[str, typer.Argument(help="NAME, NAME@ALIAS or NAME:VERSION.")],
         json_out: JsonOpt = False, home: HomeOpt = None) -> None:
    """Show one model's manifest: lineage, datasets, hyper-parameters, metrics, gate verdict."""
    with _open(ctx, home) as reg:
        manifest = reg.resolve(parse_ref(ref))
        aliases = reg.aliases(manifest.name)
    if json_out:
        _emit({"ref": manifest.ref, "aliases": sorted(a for a, v in aliases.items() if v == manifest.version),
               "manifest": manifest.model_dump(mode="json")})
        return
    out = render.console()
    for table in render.manifest_tables(manifest, aliases):
        out.print(table)


@registry_app.command()
@_handles_errors
def diff(ctx: typer.Context, a: Annotated[str, typer.Argument(help="Reference A.")],
         b: Annotated[str, typer.Argument(help="Reference B.")],
         show_all: Annotated[bool, typer.Option("--all", help="Also list fields that are equal.")] = False,
         json_out: JsonOpt = False, home: HomeOpt = None) -> None:
    """Compare two models: ONNX metadata, contract, hyper-parameters, datasets, metrics, gate verdicts."""
    with _open(ctx, home) as reg:
        result = reg.diff(parse_ref(a), parse_ref(b))
    if json_out:
        entries = result.entries if show_all else result.changes
        _emit({"a": result.a, "b": result.b, "entries": [e.model_dump(mode="json") for e in entries]})
        return
    render.console().print(render.diff_table(result, show_all=show_all))


@registry_app.command()
@_handles_errors
def promote(ctx: typer.Context, ref: Annotated[str, typer.Argument(help="NAME:VERSION (or NAME@ALIAS).")],
            alias: Annotated[str, typer.Argument(help="Alias to point at it, e.g. production.")],
            reason: ReasonOpt = "", actor: ActorOpt = None, json_out: JsonOpt = False,
            override: Annotated[bool, typer.Option(
                "--override", help="Release a model without a passed gate verdict (release policy: named "
                "actors only, with --reason; logged as an override).")] = False,
            home: HomeOpt = None) -> None:
    """Point NAME@ALIAS at a version (logged: who, when, from, to, why); the release policy decides."""
    parsed = parse_ref(ref)
    with _open(ctx, home) as reg:
        event = reg.set_alias(parsed, alias, actor=actor, reason=reason, override=override)
        current = reg.aliases(parsed.name).get(alias.strip())
    if event is None:
        if json_out:
            _emit({"ok": True, "changed": False, "name": parsed.name, "alias": alias, "version": current})
        else:
            typer.echo(f"no change: {parsed.name}@{alias} already points at version {current}")
        return
    _report_move(event, json_out)


@registry_app.command()
@_handles_errors
def rollback(ctx: typer.Context, alias_ref: Annotated[str, typer.Argument(help="NAME@ALIAS.")],
             reason: ReasonOpt = "", actor: ActorOpt = None, json_out: JsonOpt = False,
             home: HomeOpt = None) -> None:
    """Move NAME@ALIAS back to its previous target in its history."""
    with _open(ctx, home) as reg:
        event = reg.rollback(parse_alias_ref(alias_ref), actor=actor, reason=reason)
    _report_move(event, json_out)


def _report_move(event: Any, json_out: bool) -> None:
    if json_out:
        _emit(event)
        return
    frm = "—" if event.from_version is None else event.from_version
    typer.echo(f"{event.name}@{event.alias}: {frm} -> {event.to_version} ({event.action} by {event.actor}"
               f"{', ' + event.reason if event.reason else ''})")


@registry_app.command()
@_handles_errors
def history(ctx: typer.Context, ref: Annotated[str, typer.Argument(
        help="NAME@ALIAS for an alias's moves, or NAME for every event of a model.")],
        json_out: JsonOpt = False, home: HomeOpt = None) -> None:
    """Show the audit log of an alias (or of a model name)."""
    with _open(ctx, home) as reg:
        found = reg.history(parse_ref(ref))
    if json_out:
        _emit([e.model_dump(mode="json") for e in found])
        return
    render.console().print(render.events_table(f"History of {ref}", found))


@registry_app.command()
@_handles_errors
def verify(ctx: typer.Context, refs: Annotated[list[str] | None, typer.Argument(
        metavar="[NAME...]", help="Models to check: NAME (every version), NAME:VERSION or NAME@ALIAS "
        "(default: every version of every model).")] = None,
        json_out: JsonOpt = False, home: HomeOpt = None) -> None:
    """Check blobs against their sha256, manifests against their signatures, and the audit log's chain."""
    with _open(ctx, home) as reg:
        report = reg.verify(None if not refs else [parse_ref(r) for r in refs])
    if json_out:
        _emit(report)
    elif report.ok:
        legacy = f", {report.unchained_events} from before the chain" if report.unchained_events else ""
        typer.echo(f"OK: {report.checked} model version(s) verified (blob digest, signature, record); "
                   f"audit log: {report.events} event(s) chained and signed{legacy}.")
    else:
        render.console().print(render.verify_table(report))
    if not report.ok:
        raise typer.Exit(EXIT_VERIFY_FAILED)


@registry_app.command()
@_handles_errors
def export(ctx: typer.Context, ref: Annotated[str, typer.Argument(help="NAME:VERSION (or NAME@ALIAS).")],
           directory: Annotated[Path, typer.Argument(help="Directory to write into.", file_okay=False)],
           json_out: JsonOpt = False, home: HomeOpt = None) -> None:
    """Write a verified model's .onnx, manifest and public key into DIR (warns unless its gates passed)."""
    with _open(ctx, home) as reg:
        result = reg.export(parse_ref(ref), directory)
    if result.gate != "accepted":
        what = "has no gate verdict" if result.gate == "missing" else "was REJECTED by its acceptance gates"
        typer.echo(f"warning: {result.ref} {what}; it is not a releasable model", err=True)
    if json_out:
        _emit(result)
        return
    typer.echo(f"Exported {result.ref}:\n  {result.artifact}\n  {result.manifest}\n  {result.public_key}")


@registry_app.command()
@_handles_errors
def gc(ctx: typer.Context, dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="Only report what would be removed.")] = False,
        actor: ActorOpt = None, json_out: JsonOpt = False, home: HomeOpt = None) -> None:
    """Remove blobs no model version references (never a referenced one)."""
    with _open(ctx, home) as reg:
        report = reg.gc(dry_run=dry_run, actor=actor or default_actor())
    if json_out:
        _emit(report)
        return
    typer.echo(render.gc_summary(report))


@registry_app.command()
def schema(extra: Annotated[bool, typer.Option(
        "--extra", help="The schema of the training-side extra manifest instead.")] = False) -> None:
    """Print the manifest's JSON Schema."""
    schemas = list(json_schemas().values())
    sys.stdout.write(json.dumps(schemas[1 if extra else 0], indent=2, sort_keys=True) + "\n")

"""The release policy (a small TOML): which aliases need a passed gate verdict, who may override,
which ONNX metadata a model must carry, per model-name prefix.

The registry reads `HOME/registry/release_policy.toml` when it exists, else the packaged default
`registry/release_policy.toml`; `Registry(..., policy=path)` names another file.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from registry.errors import ConfigError, PolicyError
from registry.manifest import Manifest
from registry.refs import check_alias

POLICY_FILE = "release_policy.toml"
DEFAULT_POLICY = Path(__file__).resolve().parent / POLICY_FILE


class PolicyRule(BaseModel):
    """The release rule for model names starting with `prefix`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    prefix: str = Field(description="model-name prefix, e.g. 'unit/'; '' matches every name")
    gated_aliases: list[str] = Field(default_factory=list, description="aliases that need a passed verdict")
    override_actors: list[str] = Field(default_factory=list, description="who may override, with a reason")
    required_metadata: list[str] = Field(default_factory=list, description="ONNX metadata_props keys required")

    @field_validator("gated_aliases")
    @classmethod
    def _aliases(cls, value: list[str]) -> list[str]:
        return [check_alias(a) for a in value]


class ReleasePolicy(BaseModel):
    """Every rule, by prefix; the longest prefix that matches a name applies to it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: Literal[1] = 1
    rule: list[PolicyRule] = Field(min_length=1)
    source: str = ""

    def rule_for(self, name: str) -> PolicyRule:
        """Return the rule with the longest prefix of `name` (an empty rule when none matches)."""
        matching = [r for r in self.rule if name.startswith(r.prefix)]
        return max(matching, key=lambda r: len(r.prefix)) if matching else PolicyRule(prefix="")


def load_policy(path: Path | None = None, registry_dir: Path | None = None) -> ReleasePolicy:
    """Load a release policy: `path`, else `registry_dir/release_policy.toml`, else the packaged default."""
    if path is None:
        local = registry_dir / POLICY_FILE if registry_dir is not None else None
        path = local if local is not None and local.exists() else DEFAULT_POLICY
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read release policy {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"release policy {path} is not valid TOML: {exc}") from None
    if raw.get("schema_version") != 1:
        raise ConfigError(f"release policy {path} has schema_version {raw.get('schema_version')!r}; "
                          "this registry reads 1")
    try:
        return ReleasePolicy.model_validate({**raw, "source": str(path)})
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"release policy {path} is not valid: {problems}") from None


def gate_state(manifest: Manifest) -> str:
    """Return 'accepted', 'rejected' or 'missing': the gate verdict a manifest records."""
    if not manifest.gate:
        return "missing"
    return "accepted" if manifest.gate.get("accepted") is True else "rejected"


def check_promotion(policy: ReleasePolicy, manifest: Manifest, alias: str, *, actor: str,
                    override: bool, reason: str) -> bool:
    """Decide whether `manifest` may take `alias`; return True when it goes through as an override.

    PolicyError says why not: a gated alias needs an accepted verdict, else an override by an actor
    the policy names, with a reason.
    """
    rule = policy.rule_for(manifest.name)
    if alias not in rule.gated_aliases or gate_state(manifest) == "accepted":
        return False
    verdict = "has no gate verdict" if gate_state(manifest) == "missing" else "was rejected by its gates"
    why = f"{manifest.ref} {verdict}, and {alias!r} releases a model under {rule.prefix!r} ({policy.source})"
    if not override:
        raise PolicyError(f"{why}; a quality engineer named in override_actors may promote it with "
                          "--override and a --reason")
    if actor not in rule.override_actors:
        raise PolicyError(f"{why}; {actor!r} may not override (override_actors: "
                          f"{', '.join(rule.override_actors) or 'nobody'})")
    if not reason.strip():
        raise PolicyError(f"{why}; an override needs a --reason for the audit log")
    return True

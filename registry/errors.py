"""Errors the registry raises: one class per thing a person can get wrong or find broken.

Every error is a `RegistryError`, so a caller (the CLI, the fleet service) can catch one class and
show its message, which is written to be read by a quality engineer, not a developer.
"""

from __future__ import annotations


class RegistryError(Exception):
    """Base class of every error the model registry raises on purpose."""


class InvalidReferenceError(RegistryError, ValueError):
    """A model reference (`NAME`, `NAME@ALIAS`, `NAME:VERSION`) or a name/alias is malformed."""


class NotFoundError(RegistryError, LookupError):
    """A model name, version or alias that the registry does not hold."""


class ManifestError(RegistryError, ValueError):
    """A manifest (or the training-side extra manifest) that is malformed or inconsistent."""


class UnknownSchemaVersionError(ManifestError):
    """A manifest or database written with a schema version this registry does not know."""


class DatabaseSchemaError(RegistryError):
    """The metadata database has a schema version newer than this registry knows."""


class SigningKeyError(RegistryError):
    """The signing key pair is missing, unreadable, or would be overwritten without --force."""


class IntegrityError(RegistryError):
    """A blob whose bytes do not match its sha256 digest, or that is missing."""


class SignatureError(RegistryError):
    """A manifest whose Ed25519 signature is missing, invalid or made by an untrusted key."""


class AliasHistoryError(RegistryError):
    """An alias operation the alias's history does not allow (e.g. nothing to roll back to)."""


class ConfigError(RegistryError, ValueError):
    """A malformed registry configuration file (registry/config.toml)."""


class StorageError(RegistryError):
    """The blob store could not read or write (disk full, permission denied, object store down)."""


class ArtifactError(RegistryError, ValueError):
    """A file that is not a loadable single-file ONNX model, or whose metadata disagrees with its manifest."""


class DuplicateArtifactError(RegistryError):
    """The same bytes are already published under this name; a second version would hide that."""


class PolicyError(RegistryError):
    """An alias move or publication the release policy does not allow (e.g. a rejected model to production)."""


class RegistryMissingError(NotFoundError):
    """No registry where one was expected (a mistyped --home or FLEET_HOME); nothing was created."""

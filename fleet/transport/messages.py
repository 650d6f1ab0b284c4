"""The messages the fleet exchanges over Zenoh: versioned pydantic models serialized as JSON (DESIGN §5).

Every message carries `schema_version`; a payload with another version, bad JSON or a field that does not
fit is refused with a `MessageError` whose `reason` says which. Chunk payloads are raw bytes, not messages.
"""

from __future__ import annotations

import json
import math
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from fleet.transport.keys import check_chunk

SCHEMA_VERSION = 1
MAX_CHUNK_BYTES = 4 * 1024 * 1024
_HEX64 = r"^[0-9a-f]{64}$"


class MessageError(ValueError):
    """A payload that is not a valid message: `code` is bad_json | unknown_version | bad_message."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason


class Message(BaseModel):
    """Base of every fleet message: frozen, no unknown fields, `schema_version` 1."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    schema_version: Literal[1] = 1

    def to_bytes(self) -> bytes:
        """Serialize as UTF-8 JSON (the wire form)."""
        return self.model_dump_json().encode()


class UploadManifest(Message):
    """What a unit is about to upload: one file, split into `n_chunks` chunks of `chunk_size` bytes."""

    serial: str
    session: str
    robot_model: str
    file_name: str
    size: int = Field(ge=1)
    sha256: str = Field(pattern=_HEX64)
    chunk_size: int = Field(ge=1, le=MAX_CHUNK_BYTES)
    n_chunks: int = Field(ge=1)
    chunk_sha256: list[str]

    @field_validator("serial", "session")
    @classmethod
    def _key_chunk(cls, value: str) -> str:
        return check_chunk(value)

    @field_validator("file_name")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        if not value or "/" in value or "\\" in value or value in (".", "..") or value.startswith("."):
            raise ValueError(f"file_name {value!r} must be a plain file name")
        return value

    @model_validator(mode="after")
    def _chunks_fit(self) -> UploadManifest:
        expected = math.ceil(self.size / self.chunk_size)
        if self.n_chunks != expected:
            raise ValueError(f"n_chunks {self.n_chunks} != ceil(size / chunk_size) = {expected}")
        if len(self.chunk_sha256) != self.n_chunks:
            raise ValueError(f"{len(self.chunk_sha256)} chunk sha256 for {self.n_chunks} chunks")
        if any(len(h) != 64 or h.strip("0123456789abcdef") for h in self.chunk_sha256):
            raise ValueError("every chunk sha256 must be 64 lowercase hex digits")
        return self

    def chunk_length(self, index: int) -> int:
        """Return the length in bytes of chunk `index` (the last one may be shorter)."""
        return min(self.chunk_size, self.size - index * self.chunk_size)


class IntakeVerdict(Message):
    """The intake's result for one upload: accepted (with the job it queued) or a specific rejection code."""

    accepted: bool
    code: str
    reason: str
    upload_sha256: str
    job_id: str | None = None
    health: dict[str, Any] | None = Field(None, description="the unit's health (pipelines.acceptance.health)")


class ChunkStatus(Message):
    """The service's answer to a status query: which chunks of an upload it holds (resume from there)."""

    known: bool = True
    held: list[int] = Field(default_factory=list)
    corrupt: list[int] = Field(default_factory=list)
    committed: bool = False
    verdict: IntakeVerdict | None = None
    admitted: bool = Field(True, description="False: the service takes other uploads first; send nothing yet")
    position: int = Field(0, ge=0, description="when not admitted: the upload's place among those waiting (1: next)")

    def to_bytes(self) -> bytes:
        """Serialize as UTF-8 JSON; an admitted status leaves `admitted` and `position` out, as units of an
        older build expect (they refuse a status telling them to wait, back off and ask again)."""
        exclude = {"admitted", "position"} if self.admitted else None
        return self.model_dump_json(exclude=exclude).encode()


class UploadCommit(Message):
    """The unit's request to assemble and validate an upload whose chunks are all held."""

    serial: str
    session: str
    sha256: str = Field(pattern=_HEX64)


class JobProgress(Message):
    """One step of a fine-tune job: `fraction` in [0, 1] of the whole job."""

    job_id: str
    state: str
    step: str
    fraction: float = Field(ge=0.0, le=1.0)
    message: str = ""
    reasons: list[str] = Field(default_factory=list, description="each failed gate's reason, or the error")
    model: dict[str, Any] | None = Field(None, description="the published model: name, version, sha256, parent")


class ModelOffer(Message):
    """A published, signed model offered to one unit; the artifact travels inline (base64) when <= 4 MiB."""

    serial: str
    name: str
    version: int
    sha256: str = Field(pattern=_HEX64)
    size: int = Field(ge=1)
    manifest_json: str
    artifact_b64: str | None = None
    chunk_size: int | None = None
    chunk_sha256: list[str] | None = None


class ModelAck(Message):
    """A unit's answer to a model offer: installed (with the version now active) or refused with a reason."""

    serial: str
    version: int
    sha256: str
    installed: bool
    reason: str = ""
    active_version: int | None = None


M = TypeVar("M", bound=Message)


def parse_message(cls: type[M], payload: bytes | str | Any) -> M:
    """Parse a wire payload as message `cls`; raise MessageError (bad_json, unknown_version, bad_message)."""
    raw = payload.to_bytes() if hasattr(payload, "to_bytes") else payload
    try:
        data = json.loads(raw)
    except (ValueError, TypeError) as err:
        raise MessageError("bad_json", f"{cls.__name__}: payload is not JSON ({err})") from err
    if not isinstance(data, dict):
        raise MessageError("bad_message", f"{cls.__name__}: payload is not a JSON object")
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise MessageError("unknown_version", f"{cls.__name__}: schema_version {version!r} is not supported "
                           f"(this build speaks {SCHEMA_VERSION})")
    try:
        return cls.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        raise MessageError("bad_message", f"{cls.__name__}: {where}: {first['msg']}") from err

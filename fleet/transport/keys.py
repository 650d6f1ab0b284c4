"""The fleet's Zenoh key space (DESIGN §5), in one place: every key any process puts, subscribes or queries.

All keys live under the prefix `fleet/v1`. Serials and session ids are single key chunks: they may not
contain `/`, `*`, `$`, `?` or `#`.
"""

from __future__ import annotations

import re

PREFIX = "fleet/v1"
_CHUNK = re.compile(r"^[A-Za-z0-9_.:\-]+$")


def check_chunk(value: str, what: str = "key chunk") -> str:
    """Return `value` when it is usable as one key chunk (letters, digits, `_ . : -`), else raise ValueError."""
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} is not a valid key chunk (letters, digits, '_', '.', ':', '-')")
    return value


def upload_base(serial: str, session: str) -> str:
    """Return the key prefix of one upload: `fleet/v1/units/{serial}/uploads/{session}`."""
    return f"{PREFIX}/units/{check_chunk(serial, 'serial')}/uploads/{check_chunk(session, 'session')}"


def upload_manifest(serial: str, session: str) -> str:
    """Key of an upload's manifest (UploadManifest, put by the unit)."""
    return f"{upload_base(serial, session)}/manifest"


def upload_chunk(serial: str, session: str, index: int) -> str:
    """Key of one chunk's raw bytes (put by the unit)."""
    return f"{upload_base(serial, session)}/chunks/{int(index)}"


def upload_commit(serial: str, session: str) -> str:
    """Key of the commit (UploadCommit, put by the unit once every chunk is held)."""
    return f"{upload_base(serial, session)}/commit"


def upload_status(serial: str, session: str) -> str:
    """Key of the service's queryable that answers which chunks it holds (ChunkStatus)."""
    return f"{upload_base(serial, session)}/status"


def upload_verdict(serial: str, session: str) -> str:
    """Key of the intake's result for an upload (IntakeVerdict, put by the service)."""
    return f"{upload_base(serial, session)}/verdict"


def model_offer(serial: str) -> str:
    """Key of a model offer to one unit (ModelOffer, put and answered by the service)."""
    return f"{PREFIX}/units/{check_chunk(serial, 'serial')}/models/offer"


def model_ack(serial: str) -> str:
    """Key of a unit's answer to a model offer (ModelAck)."""
    return f"{PREFIX}/units/{check_chunk(serial, 'serial')}/models/ack"


def job_progress(job_id: str) -> str:
    """Key of a fine-tune job's progress (JobProgress, put by the service)."""
    return f"{PREFIX}/jobs/{check_chunk(job_id, 'job id')}/progress"


def alive_unit(serial: str) -> str:
    """Liveliness token key of a unit's agent."""
    return f"{PREFIX}/alive/units/{check_chunk(serial, 'serial')}"


def alive_service(name: str) -> str:
    """Liveliness token key of a fleet service."""
    return f"{PREFIX}/alive/services/{check_chunk(name, 'service name')}"


# Wildcards the service subscribes to or serves.
ALL_UPLOAD_MANIFESTS = f"{PREFIX}/units/*/uploads/*/manifest"
ALL_UPLOAD_CHUNKS = f"{PREFIX}/units/*/uploads/*/chunks/*"
ALL_UPLOAD_COMMITS = f"{PREFIX}/units/*/uploads/*/commit"
ALL_UPLOAD_STATUS = f"{PREFIX}/units/*/uploads/*/status"
ALL_MODEL_OFFERS = f"{PREFIX}/units/*/models/offer"
ALL_MODEL_ACKS = f"{PREFIX}/units/*/models/ack"
ALL_ALIVE_UNITS = f"{PREFIX}/alive/units/*"
ALL_ALIVE_SERVICES = f"{PREFIX}/alive/services/*"


def parse_upload_key(key: str) -> tuple[str, str, list[str]]:
    """Split `fleet/v1/units/{serial}/uploads/{session}/rest...` into (serial, session, rest); ValueError if not."""
    parts = str(key).split("/")
    if len(parts) < 7 or parts[:3] != ["fleet", "v1", "units"] or parts[4] != "uploads":
        raise ValueError(f"not an upload key: {key!r}")
    return parts[3], parts[5], parts[6:]


def parse_unit_key(key: str) -> str:
    """Return the serial of any `fleet/v1/units/{serial}/...` or `fleet/v1/alive/units/{serial}` key."""
    parts = str(key).split("/")
    if parts[:3] == ["fleet", "v1", "units"] and len(parts) > 3:
        return parts[3]
    if parts[:4] == ["fleet", "v1", "alive", "units"] and len(parts) == 5:
        return parts[4]
    raise ValueError(f"not a unit key: {key!r}")

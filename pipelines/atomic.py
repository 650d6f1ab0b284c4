"""Atomic file writes: temp file in the target folder, fsync, rename. Readers never see half a file."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], object], *, mode: int = 0o644) -> Path:
    """Call `write(binary file)` on a temp file beside `path`, fsync it and rename it over `path`.

    The file gets `mode` (0o644 for ordinary data files; 0o600 for secrets) before it becomes visible.
    Whatever `write` returns (e.g. a byte count) is ignored.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write UTF-8 text atomically."""
    data = text.encode()
    return atomic_write(path, lambda fh: fh.write(data))


def write_json_atomic(path: str | Path, payload: Any, *, indent: int = 2, sort_keys: bool = True) -> Path:
    """Write `payload` as JSON atomically (non-JSON values such as paths are written as strings)."""
    text = json.dumps(payload, indent=indent, sort_keys=sort_keys, default=str).encode()
    return atomic_write(path, lambda fh: fh.write(text))

"""Recording contract (Parquet + versioned header), readers, writers and importers."""

from pipelines.data.recording import (
    N_JOINTS,
    SCHEMA_VERSION,
    SIGNALS,
    Recording,
    RecordingError,
    RecordingHeader,
    content_hash,
    read_header,
    read_recording,
    signal_columns,
    write_recording,
)

__all__ = [
    "N_JOINTS",
    "SCHEMA_VERSION",
    "SIGNALS",
    "Recording",
    "RecordingError",
    "RecordingHeader",
    "content_hash",
    "read_header",
    "read_recording",
    "signal_columns",
    "write_recording",
]

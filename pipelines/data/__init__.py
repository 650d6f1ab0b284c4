"""Recording contract (Parquet + versioned header), readers, writers and importers."""

from pipelines.data.importer import (
    ImportMap,
    ImportMapError,
    LogImportError,
    import_file,
    import_log,
    load_import_map,
)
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
from pipelines.data.summary import RecordingSummary, summarize

__all__ = [
    "ImportMap",
    "ImportMapError",
    "LogImportError",
    "N_JOINTS",
    "SCHEMA_VERSION",
    "SIGNALS",
    "Recording",
    "RecordingError",
    "RecordingHeader",
    "RecordingSummary",
    "content_hash",
    "import_file",
    "import_log",
    "load_import_map",
    "read_header",
    "read_recording",
    "signal_columns",
    "summarize",
    "write_recording",
]

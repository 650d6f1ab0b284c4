"""The one state directory every `fleet` command uses: `--home DIR`, else `FLEET_HOME`, else the
user's data directory."""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs

HOME_ENV = "FLEET_HOME"
APP_NAME = "cobot-fleet"


def resolve_home(explicit: Path | None) -> Path:
    """Return the absolute fleet state directory (not created).

    Precedence: an explicit path (the `--home` option), then the `FLEET_HOME` environment variable
    (ignored when empty), then `platformdirs.user_data_dir("cobot-fleet")`.
    """
    if explicit is not None:
        chosen = Path(explicit)
    elif os.environ.get(HOME_ENV, "").strip():
        chosen = Path(os.environ[HOME_ENV].strip())
    else:
        chosen = Path(platformdirs.user_data_dir(APP_NAME))
    return chosen.expanduser().absolute()


def registry_root(home: Path) -> Path:
    """Return the registry's directory inside a fleet state directory (`HOME/registry`)."""
    return home / "registry"

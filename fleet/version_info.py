"""Print package versions, commit and platform: the block every CI log and acceptance report carries."""

from __future__ import annotations

import importlib.metadata as md
import platform
import subprocess
from pathlib import Path

PACKAGES = ("cobot-fleet", "numpy", "pin", "torch", "lightning", "onnx", "onnxruntime", "pyarrow",
            "pydantic", "eclipse-zenoh", "cryptography")


def git_commit() -> str:
    """Return the short commit of the source tree, or 'unknown' outside a git checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def version_info() -> dict[str, str]:
    """Return a dict of installed versions of the packages that decide a model's behaviour."""
    info = {"python": platform.python_version(), "platform": platform.platform(), "commit": git_commit()}
    for name in PACKAGES:
        try:
            info[name] = md.version(name)
        except md.PackageNotFoundError:
            info[name] = "not installed"
    return info


def main() -> None:
    """Print the version block, one `name: version` per line."""
    for key, value in version_info().items():
        print(f"{key:>16}: {value}")


if __name__ == "__main__":
    main()

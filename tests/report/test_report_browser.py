"""Real reports rendered in headless Chromium: screenshots that are not blank, and no console errors.

Needs Debian's `chromium` (`make browser-deps` installs it); skips with that reason where it is absent.
Set FLEET_REPORT_SCREENSHOTS=DIR to keep the PNGs (docs/report-example.png is made that way).
"""

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fleet.version_info import version_info
from pipelines.report.build import build_report
from pipelines.report.render import write_index, write_unit_report
from pipelines.report.verdict import write_verdict

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not found: install Debian's `chromium` "
                                                         "(make browser-deps, or apt-get install -y chromium)")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--hide-scrollbars", "--enable-logging=stderr", "--v=0"]
CONSOLE_ERROR = re.compile(r"Uncaught|CONSOLE.*(error|Error)|Refused to (load|connect|execute)")


def chromium(tmp_path: Path, url: str, *extra: str) -> subprocess.CompletedProcess:
    """Run headless Chromium once on `url` with its own profile folder; bounded by a timeout."""
    profile = tmp_path / f"profile-{len(list(tmp_path.glob('profile-*')))}"
    return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *extra, url],
                          capture_output=True, text=True, timeout=120, check=False)


def screenshot(tmp_path: Path, page: Path, png: Path, size: str = "1000,3000") -> list[str]:
    """Screenshot `page` into `png`; return the console-error lines Chromium logged."""
    done = chromium(tmp_path, page.as_uri(), f"--screenshot={png}", f"--window-size={size}")
    assert png.is_file(), f"no screenshot; chromium said: {done.stderr[-2000:]}"
    return [line for line in done.stderr.splitlines() if CONSOLE_ERROR.search(line)]


def assert_not_blank(png: Path) -> None:
    pixels = np.asarray(Image.open(png).convert("L"), dtype=float)
    inked = np.mean(pixels < 200)  # text, lines and plot marks
    assert pixels.std() > 10 and inked > 0.01, f"{png.name} looks blank: std {pixels.std():.1f}, ink {inked:.3%}"


def test_the_console_error_check_sees_a_script_error(tmp_path):
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><body><p>x</p><script>undefinedFunction();</script></body></html>")
    assert screenshot(tmp_path, page, tmp_path / "broken.png", "200,200"), "a script error went unnoticed"


def test_three_real_reports_and_the_index_render_without_errors(unit_verdicts, tmp_path):
    home, keep = tmp_path / "home", os.environ.get("FLEET_REPORT_SCREENSHOTS")
    for serial, verdict in unit_verdicts.items():
        write_verdict(home, verdict)
        html, _ = write_unit_report(build_report(verdict, environment=version_info()),
                                    home / "units" / serial / "report")
        png = tmp_path / f"report-{serial}.png"
        errors = screenshot(tmp_path, html, png)
        assert not errors, f"{serial}: console errors {errors}"
        assert_not_blank(png)
        if keep:
            shutil.copyfile(png, Path(keep) / png.name)
    index, entries, problems = write_index(home / "units")
    assert [e.serial for e in entries] == ["TGT-9", "TGT-4", "TGT-3"] and not problems  # newest first
    png = tmp_path / "index.png"
    assert not screenshot(tmp_path, index, png, "1200,700")
    assert_not_blank(png)


def test_the_index_filters_run_in_the_browser(unit_verdicts, tmp_path):
    home = tmp_path / "home"
    for serial, verdict in unit_verdicts.items():
        write_verdict(home, verdict)
        write_unit_report(build_report(verdict, rescore=False), home / "units" / serial / "report")
    index, _, _ = write_index(home / "units")

    def rows(query: str) -> dict[str, bool]:
        dom = chromium(tmp_path, index.as_uri() + query, "--dump-dom").stdout
        found = re.findall(r'<tr class="unit( hidden)?" data-outcome="(\w+)" data-flagged="(\w+)">', dom)
        return {f"{outcome}/{flag}": hidden == "" for hidden, outcome, flag in found}

    assert rows("") == {"accepted/yes": True, "rejected/no": True, "accepted/no": True}
    assert rows("?rejected") == {"accepted/yes": False, "rejected/no": True, "accepted/no": False}
    assert rows("?flagged") == {"accepted/yes": True, "rejected/no": False, "accepted/no": False}

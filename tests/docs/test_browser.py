"""The built site renders in a real browser: headless Chromium (Debian's package) opens the
front page and one API page, checks their title and content and that no script failed, and
saves a screenshot of each to ``tests/artifacts/`` (git-ignored)."""

import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from docsite import ARTIFACTS

CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome"))
                 if p), None)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium binary (scripts/setup.sh installs Debian's chromium)")
PAGES = {  # page -> (title, text that must be in its rendered DOM)
    "index.html": ("tbro", "task-based robust optimization"),
    "reference/layers.html": ("tbro.layers - tbro", 'id="tbro.layers.robust_layer.RobustLayer"'),
}


def _chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
         "--no-first-run", "--hide-scrollbars", f"--user-data-dir={tmp_path / 'profile'}",
         "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000", *args],
        capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("page", sorted(PAGES))
def test_page_renders_in_headless_chromium(site, page, tmp_path):
    url = (site / page).as_uri()
    title, marker = PAGES[page]
    dom = _chromium(tmp_path, "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert f"<title>{title}</title>" in dom.stdout
    assert marker in dom.stdout
    assert 'class="md-content"' in dom.stdout and "Traceback" not in dom.stdout
    errors = [line for line in dom.stderr.splitlines() if ":CONSOLE" in line
              and ("Uncaught" in line or "Error" in line)]
    assert not errors, errors  # the site's scripts ran without an error (offline search incl.)

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    png = ARTIFACTS / ("docs_" + page.replace("/", "_").replace(".html", ".png"))
    png.unlink(missing_ok=True)
    shot = _chromium(tmp_path, f"--screenshot={png}", "--window-size=1280,1600", url)
    assert shot.returncode == 0 and png.exists(), shot.stderr[-2000:]
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", data[16:24]) == (1280, 1600)
    from PIL import Image

    with Image.open(png) as img:  # not a blank page: text, code and navigation in many shades
        colours = img.convert("RGB").getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 100, len(colours or [])

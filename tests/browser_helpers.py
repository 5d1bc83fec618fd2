"""Headless Chromium for the browser tests (review app, dataset browser): Debian's chromium through Playwright.

Playwright's own browser download is never used; a test module skips cleanly when Playwright, Debian's
chromium or the built 3D player bundle is missing.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
# headless Chromium draws WebGL in software (SwiftShader) where no GPU is visible
CHROMIUM_ARGS = [
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-sandbox",
    "--disable-dev-shm-usage",
]


def output_dir(name: str) -> Path:
    """``test-output/<name>/`` (ignored by git): screenshots and figures for a person to look at."""
    d = ROOT / "test-output" / name
    d.mkdir(parents=True, exist_ok=True)
    return d


def launch_chromium() -> Iterator:
    """Yield a launched headless Chromium (for a module-scoped fixture), or skip saying what is missing."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="needs playwright (pip install playwright)")
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"needs Debian's chromium at {CHROMIUM} (make install, as root, installs it)")
    from mobjaverse.viewer import bundle_path

    try:
        bundle_path()
    except FileNotFoundError as e:
        pytest.skip(str(e))
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()

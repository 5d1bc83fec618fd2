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


def watch_network(page) -> dict[str, list[str]]:
    """Console errors and failed requests (network failures and HTTP 4xx/5xx answers) of ``page`` from now on."""
    seen: dict[str, list[str]] = {"console_errors": [], "failed_requests": []}
    page.on("console", lambda m: seen["console_errors"].append(m.text) if m.type == "error" else None)
    page.on("requestfailed", lambda r: seen["failed_requests"].append(f"{r.url} {r.failure}"))
    page.on("response", lambda r: seen["failed_requests"].append(f"{r.url} {r.status}") if r.status >= 400 else None)
    return seen


def fur_pixels(image, exclude=None) -> float:
    """The share of ``image (H, W, 3)``'s pixels coloured like the Fox's fur texture (orange and brown, however
    lit), leaving out pixels near the colour ``exclude`` (an overlay's); an untextured grey mesh has none."""
    import numpy as np

    r, g, b = (image[..., k].astype(int) for k in range(3))
    fur = (r - b > 50) & (r - g > 25)
    if exclude is not None:
        fur &= np.abs(image.astype(int) - np.asarray(exclude)).max(-1) >= 50
    return float(fur.mean())

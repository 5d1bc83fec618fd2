"""Shared fixtures: the real assets folder (skipped cleanly when absent) and small generated rigs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ASSETS = Path(os.environ.get("MOBJAVERSE_ASSETS", REPO.parent / "shared" / "assets"))


@pytest.fixture(scope="session")
def assets_dir() -> Path:
    """``../shared/assets``; tests that need it skip with a clear message when it is absent."""
    if not ASSETS.is_dir():
        pytest.skip(f"real assets folder {ASSETS} is absent (set MOBJAVERSE_ASSETS to point at it)")
    return ASSETS


def asset(path: str) -> Path:
    """One real asset by its path under the assets folder, skipping when missing."""
    p = ASSETS / path
    if not p.is_file():
        pytest.skip(f"real asset {p} is absent")
    return p


# The interface tests (tests/publish, tests/writers, tests/cli) share one curated folder per session.
from tests.interface_helpers import curated_small  # noqa: E402, F401

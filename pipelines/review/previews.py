"""Preview media of a clip (MP4, GIF, contact sheet) from the project's renderer, made on demand and kept.

Files are named by the clip's queue number only (``<review>/previews/<num>.<kind>``), never by a string from
a request. When the renderer (:mod:`mobjaverse.render`, the ``render`` extra) is not installed the page says
so and the in-page 3D view still plays.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger(__name__)

KINDS = {"mp4": "video/mp4", "gif": "image/gif", "sheet.png": "image/png"}


class PreviewUnavailable(Exception):
    """No preview can be made (renderer missing or failed); the message says why."""


class PreviewMaker:
    """Make and cache the previews of clips under ``folder``."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._locks: dict[int, threading.Lock] = {}
        self._guard = threading.Lock()

    def path(self, num: int, kind: str) -> Path:
        if kind not in KINDS:
            raise ValueError(f"unknown preview kind {kind!r}")
        return self.folder / f"{int(num)}.{kind}"

    def get(self, num: int, kind: str, load: Callable) -> bytes:
        """The preview bytes; ``load()`` gives ``(clip, asset)`` when the previews must be rendered."""
        p = self.path(num, kind)
        if p.is_file():
            return p.read_bytes()
        with self._guard:
            lock = self._locks.setdefault(int(num), threading.Lock())
        with lock:
            if not p.is_file():
                clip, asset = load()
                self._render(num, clip, asset)
            if not p.is_file():
                raise PreviewUnavailable(f"the renderer made no {kind} preview")
            return p.read_bytes()

    def _render(self, num: int, clip, asset) -> None:
        try:
            from mobjaverse import render  # noqa: F401
        except ImportError as e:
            raise PreviewUnavailable(f"previews need the renderer (mobjaverse.render, extra 'render'): {e}") from e
        raise PreviewUnavailable("previews need the renderer (mobjaverse.render), not yet available in this build")

    @staticmethod
    def _publish(tmp: Path, dst: Path) -> None:
        os.replace(tmp, dst)

"""Preview media of a clip (MP4, GIF, contact sheet) from the project's renderer, made on demand and kept.

Files are named by the clip's queue number only (``<review>/previews/<num>.<kind>``), never by a string from
a request. Previews the pipeline's ``render`` stage already made (``<curated>/renders/<clip>/``, named from
the clip id stored in the dataset) are served as they are. When the renderer (:mod:`mobjaverse.render`, the
``render`` extra) is not installed the page says so and the in-page 3D view still plays.
"""

from __future__ import annotations

import logging
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger(__name__)

KINDS = {"mp4": "video/mp4", "gif": "image/gif", "sheet.png": "image/png"}
_RENDERED = {"mp4": "preview.mp4", "gif": "preview.gif", "sheet.png": "contact_sheet.png", "info": "render.json"}
_DEFAULT_OPTIONS = {"views": 3, "frames": 12, "size": 256, "skeleton": True, "layout": "preview", "fill": 0.9}
_RENDER_LOCK = threading.Lock()  # one render at a time: an offscreen GL context per process


class PreviewUnavailable(Exception):
    """No preview can be made (renderer missing or failed); the message says why."""


class PreviewMaker:
    """Make and cache the previews of clips under ``folder``."""

    def __init__(self, folder: Path, backend: str = "pyrender", options=None, renders: Path | None = None):
        self.folder = Path(folder)
        self.renders = None if renders is None else Path(renders)
        self.backend = backend
        self.options = options  # a mobjaverse.render.RenderOptions, or None for the defaults above
        self._locks: dict[int, threading.Lock] = {}
        self._guard = threading.Lock()

    def path(self, num: int, kind: str) -> Path:
        if kind not in KINDS:
            raise ValueError(f"unknown preview kind {kind!r}")
        return self.folder / f"{int(num)}.{kind}"

    def rendered(self, clip_id: str, kind: str) -> Path | None:
        """The render stage's file of this kind for a clip, when the curated folder has one."""
        if self.renders is None:
            return None
        from mobjaverse.render.output import clip_folder

        p = self.renders / clip_folder(clip_id) / _RENDERED[kind]
        return p if p.is_file() else None

    def get(self, num: int, kind: str, load: Callable, clip_id: str | None = None) -> bytes:
        """The preview bytes; ``load()`` gives ``(clip, asset)`` when the previews must be rendered."""
        done = self.rendered(clip_id, kind) if clip_id is not None else None
        if done is not None:
            return done.read_bytes()
        if clip_id is not None and self.rendered(clip_id, "info") is not None:
            raise PreviewUnavailable(f"the render stage made no {kind} preview of this clip (see its render.json)")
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
            from mobjaverse.render import RenderOptions, get_backend, render_clip, write_outputs
            from mobjaverse.render.output import preview_fps, preview_frames, write_video
        except ImportError as e:
            raise PreviewUnavailable(f"previews need the renderer (mobjaverse.render, extra 'render'): {e}") from e
        self.folder.mkdir(parents=True, exist_ok=True)
        with _RENDER_LOCK, tempfile.TemporaryDirectory(dir=self.folder, prefix=".render-") as tmp:
            try:
                with get_backend(self.backend) as backend:
                    result = render_clip(clip, asset, self.options or RenderOptions(**_DEFAULT_OPTIONS), backend)
                written = write_outputs(result, tmp, frames=False, sheet=True, video="mp4")
                gif = write_video(
                    Path(written["dir"]) / "preview.gif", preview_frames(result.rgb), preview_fps(result)
                )
            except Exception as e:  # a renderer failure costs this preview, never the review
                log.warning("preview of clip %d failed", num, exc_info=True)
                raise PreviewUnavailable(f"the renderer failed: {type(e).__name__}: {e}") from e
            made = {"sheet.png": Path(written["sheet"]), "gif": gif}
            if str(written.get("preview", "")).endswith(".mp4"):
                made["mp4"] = Path(written["preview"])
            for kind, src in made.items():
                os.replace(src, self.path(num, kind))

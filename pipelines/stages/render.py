"""Previews: render every curated clip to ``<curated>/renders/<clip folder>/`` (frames, contact sheet, MP4 or GIF).

The clip's asset comes from the bind_textures stage's asset table when the pipeline has that stage (so the
bound texture is drawn), else from the ingest's. ``clip.meta["preview"]`` gets the clip's folder relative
to the curated folder; clips pass otherwise unchanged. A clip already rendered (its ``render.json`` exists)
is not rendered again, so a resumed run picks up where it stopped. A clip that cannot be rendered is kept
with a ``render_failed`` decision row and ``needs_review`` set.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from mobjaverse.data import Clip
from mobjaverse_schemas import layout

from ..base import Transform

log = logging.getLogger(__name__)


@dataclass
class RenderPreviews(Transform):
    """Options (YAML):

    Attributes:
        views, frames, size: K views x M frames at ``size`` px; ``backend``: ``pyrender`` or ``workbench``.
        video: ``mp4``, ``gif`` or ``none``; ``frames_png``: also keep every frame as a PNG.
        skeleton: draw the skeleton over the images; ``out``: folder under the curated folder.
    """

    name = "render"
    views: int = 4
    frames: int = 8
    size: int = 256
    backend: str = "pyrender"
    video: str = "mp4"
    frames_png: bool = False
    skeleton: bool = False
    out: str = layout.RENDERS_DIR

    def needs(self) -> dict[str, str]:
        from mobjaverse.render import backend_needs

        return {**backend_needs(self.backend), **({"imageio": "render"} if self.video == "mp4" else {})}

    def setup(self, context) -> None:
        super().setup(context)
        from mobjaverse.render import RenderOptions
        from mobjaverse.render.batch import AssetLookup
        from mobjaverse.render.renderer import PREVIEW_FRAMING

        # the bound asset table: in the bind_textures folder while the run goes on, published to the run's own
        # assets/ at its end; else the ingest's
        bound = [d for k, d in context.stage_dirs.items() if k == "bind_textures"]
        folders = [*bound, context.run_dir, context.source_dir]
        self._assets = AssetLookup(folders)
        self._options = RenderOptions(
            views=self.views, frames=self.frames, size=self.size, skeleton=self.skeleton, **PREVIEW_FRAMING
        )
        self._out = context.run_dir / self.out
        self._backend = None

    def transform(self, clip: Clip):
        from mobjaverse.render import clip_folder, render_clip, shared_backend, write_outputs

        folder = self._out / clip_folder(clip.clip_id)
        rel = str(Path(self.out) / folder.name)
        if not (folder / "render.json").is_file():
            try:
                if self._backend is None:
                    self._backend = shared_backend(self.backend)
                res = render_clip(clip, self._assets.get(clip.asset_id), self._options, self._backend)
                video = None if self.video == "none" else self.video
                write_outputs(res, self._out, frames=self.frames_png, video=video)
            except Exception as e:  # kept for a person to look at
                log.warning("render: %s failed: %s", clip.clip_id, e)
                return clip.replace(meta_update={"needs_review": True}), "render_failed", f"{type(e).__name__}: {e}"
        return clip.replace(meta_update={"preview": rel}), None

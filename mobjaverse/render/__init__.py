"""Rendering of clips: the posed, skinned (or bone-capsule) character from K fitted views at M frames.

    from mobjaverse.render import RenderOptions, render_clip, write_outputs, get_backend

    with get_backend("pyrender") as backend:              # or "workbench" (Blender), opened once, reused
        result = render_clip(clip, asset, RenderOptions(views=4, frames=8, size=256, mask=True), backend)
    result.rgb        # (K, M, S, S, 3) uint8;  result.mask, result.depth on request
    result.cameras    # the fitted cameras (Camera.project maps world points to pixels)
    write_outputs(result, "renders")                      # frames/, contact_sheet.png, preview.mp4, render.json

See docs/render.md. Modules: :mod:`.cameras` (camera fitting and projection), :mod:`.posing` (what is
drawn), :mod:`.renderer` (the interface), :mod:`.pyrender_backend`, :mod:`.workbench` (backends),
:mod:`.output` (files), :mod:`.batch` (a dataset folder).
"""

from .cameras import Camera, fit_cameras
from .output import clip_folder, contact_sheet, write_outputs
from .posing import Geometry, frame_indices, match_asset, pose_clip
from .renderer import (
    BACKENDS,
    Backend,
    RenderOptions,
    RenderResult,
    backend_needs,
    get_backend,
    render_clip,
    render_geometry,
    shared_backend,
)

__all__ = [
    "BACKENDS",
    "Backend",
    "backend_needs",
    "Camera",
    "Geometry",
    "RenderOptions",
    "RenderResult",
    "clip_folder",
    "contact_sheet",
    "fit_cameras",
    "frame_indices",
    "get_backend",
    "match_asset",
    "pose_clip",
    "render_clip",
    "render_geometry",
    "shared_backend",
    "write_outputs",
]

"""One interface over the render backends: :func:`render_clip` and the :class:`Backend` they implement.

A backend draws a :class:`~mobjaverse.render.posing.Geometry` from a list of
:class:`~mobjaverse.render.cameras.Camera` and returns colour and depth; everything else (posing, camera
fitting, the skeleton overlay, masks, the files written) is shared, so every backend renders the same
views of the same poses. Backends by name: ``pyrender`` (OSMesa on the CPU, EGL on a GPU) and
``workbench`` (Blender's Workbench engine in a Blender worker process).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..data import Asset, Clip
from .cameras import Camera, fit_cameras
from .posing import Geometry, pose_clip

BACKENDS = {
    "pyrender": "mobjaverse.render.pyrender_backend:PyrenderBackend",
    "workbench": "mobjaverse.render.workbench:WorkbenchBackend",
}


@dataclass(frozen=True)
class RenderOptions:
    """What to render. Defaults follow the public release (32 mm lens, 36 mm sensor, distance 3, 512 px).

    Attributes:
        views: K cameras on a ring around the clip; ``frames``: M frames spread over the clip.
        azimuth_deg: azimuth of the first view from +Z (the standardised heading) towards +X;
            ``azimuth_jitter_deg``: a random turn of the whole ring, drawn from ``seed`` (0: none).
        depth, mask: also return the depth (distance along the view axis, 0 on the background) and the
            silhouette; ``skeleton``: draw the posed skeleton over the colour image.
        textures: use the asset's texture where it has one (else the mesh is shaded in clay grey).
        layout: ``ring`` (views spread evenly) or ``preview`` (front, three-quarter, back, side, ...);
            ``fill``: above 0, each camera sits where the clip fills that share of its image (previews use 0.9).
        track: the cameras follow the root across the ground (its horizontal travel is taken out of every
            drawn frame, as the public release's renders zeroed the root translation), so a clip that walks
            far is still drawn large.
        capsule_color: colour of bone capsules (a rig without a skinned mesh); None: ``base_color``.
    """

    views: int = 4
    frames: int = 8
    size: int = 512
    distance: float = 3.0
    elevation_deg: float = 15.0
    azimuth_deg: float = 0.0
    azimuth_jitter_deg: float = 0.0
    focal_mm: float = 32.0
    sensor_mm: float = 36.0
    seed: int = 0
    depth: bool = False
    mask: bool = False
    skeleton: bool = False
    textures: bool = True
    capsule_radius: float | None = None
    background: tuple[float, float, float] = (1.0, 1.0, 1.0)
    base_color: tuple[float, float, float] = (0.72, 0.72, 0.75)
    layout: str = "ring"
    fill: float = 0.0
    track: bool = False
    capsule_color: tuple[float, float, float] | None = None

    def replace(self, **changes) -> RenderOptions:
        return dataclasses.replace(self, **changes)


@dataclass
class RenderResult:
    """Images of one clip: ``rgb (K, M, S, S, 3)`` uint8, and on request ``depth`` (float32) and ``mask`` (bool).

    ``frames`` are the clip's frame indices, ``cameras`` the K views, ``kind`` what was drawn
    (``skinned_mesh`` or ``bone_capsules``), ``textured`` whether the asset's texture was used.
    """

    clip_id: str
    rgb: np.ndarray
    cameras: list[Camera]
    frames: np.ndarray
    kind: str
    textured: bool
    backend: str
    fps: float
    depth: np.ndarray | None = None
    mask: np.ndarray | None = None
    joints_2d: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)


class Backend:
    """A renderer. ``draw`` returns colour ``(K, M, S, S, 3)`` uint8 and depth ``(K, M, S, S)`` float32 (0 = none)."""

    name = "backend"

    def draw(self, geometry: Geometry, cameras: list[Camera], options: RenderOptions) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def close(self) -> None:
        """Free what the backend holds (GL contexts, worker processes)."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def backend_needs(name: str) -> dict[str, str]:
    """The optional modules rendering with backend ``name`` imports: ``module -> the extra that installs it``
    (the workbench backend runs Blender in worker processes: its environment is checked when it starts)."""
    need = {"PIL": "render"}  # contact sheets, GIFs, the skeleton overlay
    if name == "pyrender":
        need.update(pyrender="render", OpenGL="render")
    return need


def get_backend(name: str = "pyrender", **kwargs) -> Backend:
    """A backend by name (imported on use; a missing optional dependency names the extra to install)."""
    if name not in BACKENDS:
        raise ValueError(f"unknown render backend {name!r}; known: {sorted(BACKENDS)}")
    from importlib import import_module

    module, cls = BACKENDS[name].split(":")
    return getattr(import_module(module), cls)(**kwargs)


_SHARED: dict[str, Backend] = {}


def shared_backend(name: str = "pyrender") -> Backend:
    """One backend per process and name, opened on first use and closed at exit.

    Opening a backend is the slow part (a GL context and its shaders, or a Blender worker: seconds), so
    pipeline stages, which are built once per task, share one per worker process. Never close it yourself.
    """
    b = _SHARED.get(name)
    if b is None:
        import atexit

        b = _SHARED[name] = get_backend(name)
        atexit.register(b.close)
    return b


#: What previews of curated clips use (the render stage, ``mobjaverse render``, the browse site, the review app):
#: front, three-quarter and back views, each framed so the figure fills most of it, following the root, bone
#: capsules in a colour that stands out on the white background.
PREVIEW_FRAMING = {"layout": "preview", "fill": 0.9, "track": True, "capsule_color": (0.2, 0.4, 0.78)}


def cameras_for(geometry: Geometry, options: RenderOptions) -> list[Camera]:
    """The K cameras of ``options`` fitted to the clip (the ring turned by the seeded jitter, if any)."""
    az = options.azimuth_deg
    if options.azimuth_jitter_deg:
        rng = np.random.default_rng(options.seed)
        az += float(rng.uniform(-options.azimuth_jitter_deg, options.azimuth_jitter_deg))
    return fit_cameras(
        geometry.bounds_points,
        options.views,
        options.size,
        options.distance,
        options.elevation_deg,
        az,
        options.focal_mm,
        options.sensor_mm,
        layout=options.layout,
        fill=options.fill,
    )


def draw_skeleton(rgb: np.ndarray, joints_2d: np.ndarray, parents: np.ndarray, width: int = 2) -> np.ndarray:
    """The skeleton (bones as lines, joints as dots) drawn over one ``(S, S, 3)`` image."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(rgb)
    d = ImageDraw.Draw(im)
    for j, p in enumerate(parents):
        if p >= 0:
            d.line([tuple(joints_2d[p]), tuple(joints_2d[j])], fill=(220, 40, 40), width=width)
    r = max(width, 2)
    for x, y in joints_2d:
        d.ellipse([x - r, y - r, x + r, y + r], fill=(30, 60, 200))
    return np.asarray(im)


def tracked(geometry: Geometry) -> Geometry:
    """``geometry`` with the root's horizontal travel since the first drawn frame taken out of every frame."""
    if len(geometry.frames) == 0 or geometry.joints.shape[1] == 0:
        return geometry
    shift = np.zeros_like(geometry.joints[:, :1, :])  # (M, 1, 3)
    shift[:, 0, [0, 2]] = geometry.joints[:, 0, [0, 2]] - geometry.joints[:1, 0, [0, 2]]
    vertices = geometry.vertices - shift.astype(geometry.vertices.dtype)
    joints = geometry.joints - shift.astype(geometry.joints.dtype)
    bounds = np.concatenate([vertices.reshape(-1, 3), joints.reshape(-1, 3)])
    return dataclasses.replace(geometry, vertices=vertices, joints=joints, bounds_points=bounds)


def render_geometry(
    geometry: Geometry, options: RenderOptions, backend: Backend, clip_id: str = "", fps: float = 30.0
) -> RenderResult:
    if options.track:
        geometry = tracked(geometry)
    if geometry.kind == "bone_capsules" and options.capsule_color is not None:
        options = options.replace(base_color=tuple(options.capsule_color))
    cameras = cameras_for(geometry, options)
    rgb, depth = backend.draw(geometry, cameras, options)
    j2d = np.stack([cam.project(geometry.joints)[0] for cam in cameras])  # (K, M, J, 2)
    if options.skeleton:
        rgb = np.stack(
            [
                [draw_skeleton(rgb[k, m], j2d[k, m], geometry.parents) for m in range(rgb.shape[1])]
                for k in range(rgb.shape[0])
            ]
        )
    return RenderResult(
        clip_id,
        rgb,
        cameras,
        geometry.frames,
        geometry.kind,
        geometry.textured,
        backend.name,
        fps,
        depth if options.depth else None,
        (depth > 0) if options.mask else None,
        j2d,
    )


def render_clip(
    clip: Clip, asset: Asset | None = None, options: RenderOptions | None = None, backend: Backend | str = "pyrender"
) -> RenderResult:
    """Render ``clip`` (posed with its ``asset``'s skinned mesh, or as bone capsules) from K views at M frames.

    ``backend`` is a name or an open :class:`Backend` (reuse one across clips: opening a GL context or a
    Blender worker is the slow part). The same inputs and options give the same images.
    """
    options = options or RenderOptions()
    geometry = pose_clip(clip, asset, options.frames, options.textures, options.capsule_radius)
    own = isinstance(backend, str)
    b = get_backend(backend) if own else backend
    try:
        result = render_geometry(geometry, options, b, clip.clip_id, clip.motion.fps)
    finally:
        if own:
            b.close()
    result.meta["num_frames"] = clip.motion.num_frames
    return result

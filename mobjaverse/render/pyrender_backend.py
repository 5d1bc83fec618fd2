"""The pyrender backend: OpenGL offscreen rendering through OSMesa (CPU) or EGL (GPU).

The GL platform is chosen once per process, before OpenGL is first imported: ``PYOPENGL_PLATFORM`` when set,
else ``egl`` where an NVIDIA device or a DRI render node exists and ``osmesa`` otherwise (Debian's
``libosmesa6``, PyOpenGL >= 3.1.5). Needs the ``render`` extra (``pip install 'mobjaverse[render]'`` and
then ``pip install 'PyOpenGL>=3.1.5'``, since pyrender pins an older PyOpenGL).

Each frame's posed mesh is uploaded as a new primitive with smooth normals; one camera and one
directional light (at the camera) are moved from view to view; the material is double sided, so mirrored
or badly wound meshes still render.
"""

from __future__ import annotations

import glob
import logging
import os

import numpy as np

from .cameras import Camera
from .posing import Geometry
from .renderer import Backend, RenderOptions

log = logging.getLogger(__name__)


def default_platform() -> str:
    """``egl`` where a GPU render device is visible, else ``osmesa`` (``PYOPENGL_PLATFORM`` wins)."""
    env = os.environ.get("PYOPENGL_PLATFORM")
    if env:
        return env
    if glob.glob("/dev/nvidia[0-9]*"):
        return "egl"
    return "osmesa"


def _import_pyrender(platform: str | None):
    os.environ.setdefault("PYOPENGL_PLATFORM", platform or default_platform())
    try:
        import pyrender
    except ImportError as e:
        raise ImportError(
            "the pyrender render backend needs the 'render' extra: pip install 'mobjaverse[render]' "
            "'PyOpenGL>=3.1.5' (and libosmesa6 for CPU rendering)"
        ) from e
    return pyrender


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted smooth normals ``(N, 3)`` (unit; zero-area neighbourhoods get +Y)."""
    v = vertices.astype(np.float64)
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for c in range(3):
        for k in range(3):
            n[:, c] += np.bincount(faces[:, k], fn[:, c], minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.where(norm > 1e-20, n / np.where(norm > 1e-20, norm, 1), np.array([0.0, 1.0, 0.0]))
    return out.astype(np.float32)


class PyrenderBackend(Backend):
    """pyrender on OSMesa or EGL; keeps one offscreen context per image size."""

    name = "pyrender"

    def __init__(self, platform: str | None = None):
        self.pyrender = _import_pyrender(platform)
        self.platform = os.environ.get("PYOPENGL_PLATFORM")
        self._renderer = None
        self._size = None

    def _offscreen(self, size: int):
        if self._renderer is None or self._size != size:
            self.close()
            self._renderer = self.pyrender.OffscreenRenderer(size, size)
            self._size = size
        return self._renderer

    def _material(self, geometry: Geometry, options: RenderOptions):
        pr = self.pyrender
        if geometry.textured:
            tex = geometry.texture
            channels = "RGBA" if tex.shape[-1] == 4 else "RGB"
            return pr.MetallicRoughnessMaterial(
                baseColorTexture=pr.Texture(source=tex, source_channels=channels),
                metallicFactor=0.0,
                roughnessFactor=0.9,
                doubleSided=True,
                alphaMode="OPAQUE",
            )
        return pr.MetallicRoughnessMaterial(
            baseColorFactor=[*options.base_color, 1.0], metallicFactor=0.0, roughnessFactor=0.85, doubleSided=True
        )

    def draw(self, geometry: Geometry, cameras: list[Camera], options: RenderOptions):
        pr = self.pyrender
        size = options.size
        r = self._offscreen(size)
        scene = pr.Scene(bg_color=[*options.background, 1.0], ambient_light=[0.35, 0.35, 0.35])
        cam0 = cameras[0]
        c = size / 2.0
        cam = pr.IntrinsicsCamera(cam0.focal_px, cam0.focal_px, c, c, znear=cam0.znear, zfar=cam0.zfar)
        cam_node = scene.add(cam, pose=cam0.pose)
        light_node = scene.add(pr.DirectionalLight(color=np.ones(3), intensity=2.6), pose=cam0.pose)
        material = self._material(geometry, options)
        k, m = len(cameras), len(geometry.frames)
        rgb = np.empty((k, m, size, size, 3), np.uint8)
        depth = np.empty((k, m, size, size), np.float32)
        for i in range(m):
            verts = geometry.vertices[i]
            prim = pr.Primitive(
                positions=verts,
                normals=vertex_normals(verts, geometry.faces),
                indices=geometry.faces,
                texcoord_0=geometry.uvs if geometry.textured else None,
                material=material,
                mode=4,
            )
            mesh_node = scene.add(pr.Mesh([prim]))
            for v, camera in enumerate(cameras):
                scene.set_pose(cam_node, camera.pose)
                scene.set_pose(light_node, camera.pose)
                color, d = r.render(scene)
                rgb[v, i] = color[..., :3]
                depth[v, i] = d
            scene.remove_node(mesh_node)
        return rgb, depth

    def close(self) -> None:
        if self._renderer is not None:
            try:
                self._renderer.delete()
            except Exception:  # a context already gone at interpreter exit
                log.debug("offscreen renderer delete failed", exc_info=True)
            self._renderer = None

"""Pinhole cameras fitted to a clip's bounding box over all its frames.

The public Mobjaverse release rendered with a 32 mm lens on a 36 mm sensor, the camera 3 units from the
character, 512 px square. Here the clip is measured first: the box of every posed vertex (or joint) over
all frames gives a centre ``c`` and a half diagonal ``r``; the K cameras sit on a ring around ``c`` at
``distance * r`` (3 by default, so the whole clip's box fits with a margin), ``elevation`` degrees
above the horizon, at azimuths ``azimuth + 360 k / K`` measured from +Z (the heading the standardise
stage points clips along) towards +X. Every camera looks at ``c`` with +Y up.

Previews use the ``preview`` layout instead of the even ring: the views come from :data:`PREVIEW_AZIMUTHS`
(front, three-quarter, back, side, ...) and, with ``fill``, each camera moves in until the clip's points fill
that share of its image, so the figure is large enough to see what it is.

Conventions: a camera's ``pose`` is camera-to-world in OpenGL's convention (the camera looks along its
-Z, +Y up), as pyrender and Blender use it; :meth:`Camera.project` gives continuous pixel coordinates
``(u, v)`` with pixel ``(i, j)`` covering ``[i, i+1) x [j, j+1)``, ``v`` growing downwards (image rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """One view: square image of ``size`` px, focal length ``focal_px``, camera-to-world ``pose (4, 4)``."""

    pose: np.ndarray
    focal_px: float
    size: int
    znear: float
    zfar: float
    azimuth_deg: float = 0.0
    elevation_deg: float = 0.0

    @property
    def intrinsics(self) -> np.ndarray:
        """``(3, 3)`` K in the image-row convention (principal point at the image centre)."""
        c = self.size / 2.0
        return np.array([[self.focal_px, 0, c], [0, self.focal_px, c], [0, 0, 1]], np.float64)

    @property
    def world_to_camera(self) -> np.ndarray:
        return np.linalg.inv(self.pose)

    def camera_points(self, points: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` in the camera frame (OpenGL: in front of the camera means z < 0)."""
        p = np.asarray(points, np.float64)
        m = self.world_to_camera
        return p @ m[:3, :3].T + m[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``(..., 2)`` and depth along the view axis ``(...,)`` of world points."""
        q = self.camera_points(points)
        depth = -q[..., 2]
        safe = np.where(np.abs(depth) > 1e-12, depth, 1e-12)
        c = self.size / 2.0
        u = c + self.focal_px * q[..., 0] / safe
        v = c - self.focal_px * q[..., 1] / safe
        return np.stack([u, v], axis=-1), depth


def focal_pixels(size: int, focal_mm: float = 32.0, sensor_mm: float = 36.0) -> float:
    """Focal length in pixels of a ``focal_mm`` lens on a ``sensor_mm`` wide sensor imaged at ``size`` px."""
    return size * focal_mm / sensor_mm


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 1.0, 0.0)) -> np.ndarray:
    """Camera-to-world ``(4, 4)`` of a camera at ``eye`` looking at ``target`` (OpenGL convention)."""
    eye, target, up = (np.asarray(x, np.float64) for x in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:  # looking straight up or down: any right vector will do
        right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, back, eye
    return pose


#: View azimuths of the ``preview`` layout, in the order views are added: front, three-quarter, back, side, the
#: other side, the other three-quarters.
PREVIEW_AZIMUTHS = (0.0, 45.0, 180.0, 90.0, 270.0, 315.0, 135.0, 225.0)
LAYOUTS = ("ring", "preview")


def view_azimuths(views: int, azimuth_deg: float = 0.0, layout: str = "ring") -> list[float]:
    """The ``views`` azimuths of a layout: ``ring`` spreads them evenly from ``azimuth_deg``; ``preview`` takes
    :data:`PREVIEW_AZIMUTHS` (then the gaps between them), turned by ``azimuth_deg``."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown camera layout {layout!r}: choose one of {', '.join(LAYOUTS)}")
    if layout == "ring":
        return [azimuth_deg + 360.0 * k / views for k in range(views)]
    base = list(PREVIEW_AZIMUTHS)
    step = 45.0
    while len(base) < views:
        step /= 2
        base += [a + step for a in sorted(base) if a + step not in base][: views - len(base)]
    return [azimuth_deg + a for a in base[:views]]


def _max_tangent(points: np.ndarray, centre: np.ndarray, direction: np.ndarray, d: float) -> float:
    """The largest ``|x| / depth`` or ``|y| / depth`` of ``points`` seen from ``centre + d * direction``."""
    m = np.linalg.inv(look_at(centre + d * direction, centre))
    q = points @ m[:3, :3].T + m[:3, 3]
    depth = -q[:, 2]
    if np.any(depth <= 1e-9):
        return float("inf")
    return float(np.max(np.abs(q[:, :2]) / depth[:, None]))


def _tight_distance(
    points: np.ndarray, centre: np.ndarray, direction: np.ndarray, radius: float, fill: float, f: float, size: int
) -> float:
    """The distance along ``direction`` from ``centre`` at which ``points`` fill ``fill`` of the image (the
    largest angle shrinks as the camera backs away, so a bisection finds it)."""
    target = fill * size / 2.0 / f  # the tangent of the largest angle a point may have from the view axis
    lo, hi = 1.0001 * radius, 4.0 * radius
    while _max_tangent(points, centre, direction, hi) > target and hi < 1e6 * radius:
        lo, hi = hi, 2.0 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _max_tangent(points, centre, direction, mid) > target:
            lo = mid
        else:
            hi = mid
    return hi


def bounds(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and half diagonal of the axis-aligned box of ``points (..., 3)`` (half diagonal at least 1e-3)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return np.zeros(3), 1.0
    lo, hi = p.min(0), p.max(0)
    return (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)


def fit_cameras(
    points: np.ndarray,
    views: int = 4,
    size: int = 512,
    distance: float = 3.0,
    elevation_deg: float = 15.0,
    azimuth_deg: float = 0.0,
    focal_mm: float = 32.0,
    sensor_mm: float = 36.0,
    layout: str = "ring",
    fill: float = 0.0,
) -> list[Camera]:
    """``views`` cameras around the box of ``points (..., 3)`` (every frame of the clip).

    Args:
        distance: camera distance in half diagonals of the box (3: the box fills about two thirds of the
            frame with the default lens).
        azimuth_deg: azimuth of the first view, from +Z towards +X.
        layout: ``ring`` (evenly spread) or ``preview`` (front, three-quarter, back, ...; :func:`view_azimuths`).
        fill: when above 0, each camera instead sits where the points fill this share (at most 1) of its image.
    """
    if views < 1:
        raise ValueError(f"views must be at least 1, got {views}")
    if not 0 <= fill <= 1:
        raise ValueError(f"fill must be in [0, 1], got {fill}")
    centre, radius = bounds(points)
    f = focal_pixels(size, focal_mm, sensor_mm)
    el = np.radians(elevation_deg)
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) > 20000:  # the extent is all that matters: a strided subset keeps the fit cheap
        pts = pts[:: len(pts) // 20000 + 1]
    cams = []
    for az_deg in view_azimuths(views, azimuth_deg, layout):
        az = np.radians(az_deg)
        direction = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        d = distance * radius
        if fill > 0 and len(pts):
            d = _tight_distance(pts, centre, direction, radius, fill, f, size)
        pose = look_at(centre + d * direction, centre)
        cams.append(
            Camera(
                pose,
                f,
                int(size),
                znear=max(d - 2 * radius, d * 1e-3),
                zfar=d + 2 * radius,
                azimuth_deg=float(az_deg),
                elevation_deg=float(elevation_deg),
            )
        )
    return cams

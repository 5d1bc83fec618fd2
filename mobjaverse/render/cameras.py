"""Pinhole cameras fitted to a clip's bounding box over all its frames.

The public Mobjaverse release rendered with a 32 mm lens on a 36 mm sensor, the camera 3 units from the
character, 512 px square. Here the clip is measured first: the box of every posed vertex (or joint) over
all frames gives a centre ``c`` and a half diagonal ``r``; the K cameras sit on a ring around ``c`` at
``distance * r`` (3 by default, so the whole clip's box fits with a margin), ``elevation`` degrees
above the horizon, at azimuths ``azimuth + 360 k / K`` measured from +Z (the heading the standardise
stage points clips along) towards +X. Every camera looks at ``c`` with +Y up.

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
) -> list[Camera]:
    """``views`` cameras on a ring around the box of ``points (..., 3)`` (every frame of the clip).

    Args:
        distance: camera distance in half diagonals of the box (3: the box fills about two thirds of the
            frame with the default lens).
        azimuth_deg: azimuth of the first view, from +Z towards +X.
    """
    if views < 1:
        raise ValueError(f"views must be at least 1, got {views}")
    centre, radius = bounds(points)
    d = distance * radius
    f = focal_pixels(size, focal_mm, sensor_mm)
    el = np.radians(elevation_deg)
    cams = []
    for k in range(views):
        az_deg = azimuth_deg + 360.0 * k / views
        az = np.radians(az_deg)
        eye = centre + d * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        pose = look_at(eye, centre)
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

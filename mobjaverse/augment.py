"""Motion augmentation of clip windows: reflection, a turn of heading, a change of playback speed.

Each is exact under the project's elastic forward kinematics (docs/conventions.md): the augmented
window is the FK of another valid clip, not an approximation of one.

* **Mirror** reflects the whole clip, skeleton included, in the plane ``x = 0`` (``M = diag(-1, 1, 1)``).
  Positions and offsets negate ``x``; a rotation ``R`` becomes ``M R M``, which for a quaternion
  ``(w, x, y, z)`` is ``(w, x, -y, -z)``. Every posed global then satisfies ``m*' = M m* M`` and
  ``p*' = M p*``: a mirrored creature performing the mirrored motion (the tree is unchanged).
* **Yaw** turns the posed clip about the world's up axis (+Y) through the root's rest position. Only the
  root's channels change: with ``Y`` the turn and ``m_0`` the root's rest orientation,
  ``r'_0 = m_0^-1 Y m_0 r_0`` and ``o'_0 = m_0^-1 Y m_0 o_0``, so ``m*'_0 = Y m*_0`` and every joint's
  posed position turns rigidly about ``p_0``. The rest pose is unchanged.
* **Speed** plays the clip ``s`` times as fast: output frame ``k`` is the source at time ``start + k s``,
  rotations by slerp and offsets (the root's travel included) linearly between the two nearest frames.
  The frame rate is kept, so the motion is faster (``s > 1``) or slower.

:class:`MotionAugment` draws these per window from a seeded generator; :class:`mobjaverse.torch_data.
ClipWindowDataset` applies it with a generator seeded by ``(seed, epoch, index)``, so an augmented item is the
same whichever worker loads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import quat

__all__ = ["MotionAugment", "mirror", "turn_heading", "resample_window"]


def mirror(item: dict[str, Any]) -> dict[str, Any]:
    """``item`` reflected in the plane ``x = 0`` (skeleton and motion); a new dict, inputs untouched."""
    out = dict(item)
    for key, sign in (("rest_positions", _X), ("offsets", _X), ("rest_rotations", _YZ), ("rotations", _YZ)):
        out[key] = np.asarray(item[key], dtype=np.float32) * sign
    return out


_X = np.array([-1, 1, 1], dtype=np.float32)
_YZ = np.array([1, 1, -1, -1], dtype=np.float32)


def turn_heading(item: dict[str, Any], angle: float) -> dict[str, Any]:
    """``item`` turned by ``angle`` radians about +Y through the root's rest position (root channels only)."""
    out = dict(item)
    m0 = np.asarray(item["rest_rotations"][0], dtype=np.float64)
    yaw = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.float64(angle))
    local = quat.mul(quat.mul(quat.conj(m0), yaw), m0)  # m_0^-1 Y m_0: the turn in the root's rest frame
    rot = np.array(item["rotations"], dtype=np.float32)
    off = np.array(item["offsets"], dtype=np.float32)
    rot[:, 0] = quat.normalize(quat.mul(local[None], rot[:, 0].astype(np.float64)))
    off[:, 0] = quat.rotate(local, off[:, 0].astype(np.float64))
    out["rotations"], out["offsets"] = rot, off
    return out


def resample_window(rotations: np.ndarray, offsets: np.ndarray, start: float, speed: float,
                    frames: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``frames`` frames at source times ``start + k * speed`` (slerp / lerp between neighbours).

    Times must lie within the clip (``start + (frames - 1) * speed <= len(rotations) - 1``).
    """
    n = len(rotations)
    times = start + speed * np.arange(frames, dtype=np.float64)
    if frames and (times[0] < 0 or times[-1] > n - 1 + 1e-6):
        raise ValueError(f"resample_window: times {times[0]:.3f}..{times[-1]:.3f} outside a clip of {n} frames")
    lo = np.clip(np.floor(times).astype(np.int64), 0, n - 1)
    hi = np.minimum(lo + 1, n - 1)
    f = (times - lo)[:, None]
    rot = quat.slerp(rotations[lo].astype(np.float64), rotations[hi].astype(np.float64), f)
    off = offsets[lo] * (1 - f[..., None]) + offsets[hi] * f[..., None]
    return rot.astype(np.float32), off.astype(np.float32)


@dataclass(frozen=True)
class MotionAugment:
    """What to draw per window. All off by default (``MotionAugment()`` changes nothing).

    Args:
        mirror: probability of reflecting the window (see the module docstring).
        yaw_degrees: the turn of heading is uniform in ``[-yaw_degrees, yaw_degrees]`` (180: all round; 0: none).
        speed: ``(low, high)`` range of the playback-speed factor, drawn log-uniformly (``(1, 1)``: none).
    """

    mirror: float = 0.0
    yaw_degrees: float = 0.0
    speed: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self):
        if not 0.0 <= self.mirror <= 1.0:
            raise ValueError(f"MotionAugment.mirror is a probability, got {self.mirror}")
        if not 0.0 <= self.yaw_degrees <= 180.0:
            raise ValueError(f"MotionAugment.yaw_degrees must be in [0, 180], got {self.yaw_degrees}")
        lo, hi = (float(s) for s in self.speed)
        if not 0.0 < lo <= hi:
            raise ValueError(f"MotionAugment.speed must be (low, high) with 0 < low <= high, got {self.speed}")
        object.__setattr__(self, "speed", (lo, hi))

    @classmethod
    def from_config(cls, d: dict[str, Any] | None) -> MotionAugment | None:
        """From a config mapping (``{"mirror": 0.5, "yaw_degrees": 180, "speed": [0.8, 1.25]}``); None if empty."""
        if not d:
            return None
        unknown = sorted(set(d) - {"mirror", "yaw_degrees", "speed"})
        if unknown:
            raise ValueError(f"augment: unknown keys {unknown}; expected mirror, yaw_degrees, speed")
        aug = cls(**{k: (tuple(v) if k == "speed" else float(v)) for k, v in d.items()})
        return aug if aug.active else None

    @property
    def active(self) -> bool:
        return self.mirror > 0 or self.yaw_degrees > 0 or self.speed != (1.0, 1.0)

    def draw_speed(self, rng: np.random.Generator) -> float:
        lo, hi = self.speed
        return lo if lo == hi else float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    def crop(self, num_frames: int, window: int, speed: float, rng: np.random.Generator,
             random_start: bool = True) -> tuple[float, float, int]:  # fmt: skip
        """``(start, speed, frames)`` of a window of at most ``window`` frames at ``speed`` in a clip.

        A clip too short for the whole window at ``speed`` gives as many frames as fit (as an unaugmented
        short clip does); the start is uniform over the positions that fit (0 unless ``random_start``).
        """
        if num_frames <= 1 or window <= 1:
            return 0.0, 1.0, min(num_frames, window)
        frames = min(window, int(math.floor((num_frames - 1) / speed + 1e-9)) + 1)
        room = (num_frames - 1) - (frames - 1) * speed
        start = float(rng.uniform(0.0, room)) if random_start and room > 0 else 0.0
        return start, speed, frames

    def apply(self, item: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        """Mirror and turn ``item`` (a window whose speed change, if any, is already applied)."""
        if self.mirror > 0 and rng.random() < self.mirror:
            item = mirror(item)
        if self.yaw_degrees > 0:
            item = turn_heading(item, math.radians(rng.uniform(-self.yaw_degrees, self.yaw_degrees)))
        return item

"""Augmentation of clip windows: reflection, a turn of heading, a change of playback speed, and changes of the tree.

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
* **Prune** removes leaves (a few at a time, so a whole limb's end or a whole short limb may go). Every joint
  kept keeps its channels, and since a joint's posed frame depends only on its ancestors, every kept joint's
  posed global is exactly what it was: the window shows the same creature with a smaller tree.
* **Graft** copies a limb (the subtree of a joint, with its channels) onto the same parent, its rest pose
  turned about the world's up axis (+Y) by ``Q`` through the parent's rest position: ``p'_i = p_f + Q (p_i − p_f)``
  and ``m'_i = Q m_i`` for every joint ``i`` of the copy. The original joints are untouched, and the copy's
  posed globals are the original limb's turned rigidly about the parent's posed position by ``A Q A⁻¹`` with
  ``A = m*_f m_f⁻¹`` (``m*'_i = A Q A⁻¹ m*_i``): the creature grows one more limb moving as its twin does.

The tree transforms make the training set's topologies more diverse than its rigs (more limbs, shorter
chains), for a model that must read skeletons it has not seen; the others vary the motion on the same tree.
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
from .topology import joint_depths, subtree_sums, topology_hash

__all__ = [
    "MotionAugment",
    "graft_limb",
    "keep_joints",
    "mirror",
    "prune_leaves",
    "resample_window",
    "subtree",
    "turn_heading",
]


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


#: Per-joint item keys and the axis their joints lie on.
_JOINT_KEYS = {"rotations": 1, "offsets": 1, "rest_rotations": 0, "rest_positions": 0, "joint_skin_weight": 0}


def _retree(item: dict[str, Any], out: dict[str, Any], parents: np.ndarray) -> dict[str, Any]:
    """``out`` with ``parents`` and what derives from the tree (``depth``, ``topology_hash``) as in ``item``."""
    out["parents"] = parents
    if "depth" in item:
        out["depth"] = joint_depths(parents)
    if "topology_hash" in item:
        out["topology_hash"] = topology_hash(parents)
    return out


def keep_joints(item: dict[str, Any], keep: np.ndarray) -> dict[str, Any]:
    """``item`` with only the joints where ``keep (J,)`` is True, which must hold the root and every kept
    joint's parent (so the kept joints form a tree rooted at joint 0, in the same order)."""
    parents = np.asarray(item["parents"], dtype=np.int64)
    keep = np.asarray(keep, dtype=bool)
    if keep.shape != parents.shape or not keep[0]:
        raise ValueError("keep_joints: keep must be a (J,) mask that keeps the root")
    if np.any(keep[1:] & ~keep[np.maximum(parents[1:], 0)]):
        raise ValueError("keep_joints: a kept joint's parent is dropped")
    new_index = np.cumsum(keep) - 1  # new position of each kept joint
    out = dict(item)
    for key, axis in _JOINT_KEYS.items():
        if key in item:
            out[key] = np.compress(keep, np.asarray(item[key]), axis=axis)
    kept = parents[keep]
    return _retree(item, out, np.where(kept < 0, -1, new_index[np.maximum(kept, 0)]).astype(np.int64))


def prune_leaves(item: dict[str, Any], count: int, rng: np.random.Generator) -> dict[str, Any]:
    """``item`` with ``count`` leaves removed one after another (each a uniformly drawn leaf of the tree left
    by the removals before it, so a chain can shorten by several joints); the root always stays."""
    parents = np.asarray(item["parents"], dtype=np.int64)
    j = len(parents)
    keep = np.ones(j, dtype=bool)
    children = np.bincount(parents[1:], minlength=j) if j > 1 else np.zeros(j, np.int64)
    for _ in range(min(int(count), j - 1)):
        leaves = np.flatnonzero(keep & (children == 0))
        leaves = leaves[leaves != 0]
        if len(leaves) == 0:
            break
        leaf = int(rng.choice(leaves))
        keep[leaf] = False
        children[parents[leaf]] -= 1
    return keep_joints(item, keep)


def subtree(parents: np.ndarray, joint: int) -> np.ndarray:
    """``(J,)`` bool: ``joint`` and its descendants (parents topologically sorted)."""
    parents = np.asarray(parents, dtype=np.int64)
    inside = np.zeros(len(parents), dtype=bool)
    inside[joint] = True
    for i in range(joint + 1, len(parents)):
        inside[i] = parents[i] >= 0 and inside[parents[i]]
    return inside


def graft_limb(item: dict[str, Any], joint: int, angle: float) -> dict[str, Any]:
    """``item`` with a copy of the subtree of ``joint`` (not the root) attached to its parent, after the
    existing joints, its rest pose turned by ``angle`` radians about +Y through the parent's rest position."""
    parents = np.asarray(item["parents"], dtype=np.int64)
    if not 0 < joint < len(parents):
        raise ValueError(f"graft_limb: joint {joint} is the root or not in a tree of {len(parents)} joints")
    src = np.flatnonzero(subtree(parents, joint))  # ascending, so copies stay topologically sorted
    j = len(parents)
    to_copy = {int(s): j + k for k, s in enumerate(src)}
    new_par = np.array([parents[joint]] + [to_copy[int(parents[s])] for s in src[1:]], dtype=np.int64)
    turn = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.float64(angle))
    pivot = np.asarray(item["rest_positions"], dtype=np.float64)[parents[joint]]
    rest_pos = np.asarray(item["rest_positions"], dtype=np.float64)[src]
    rest_rot = np.asarray(item["rest_rotations"], dtype=np.float64)[src]
    copies = {
        "rest_positions": quat.rotate(turn, rest_pos - pivot) + pivot,
        "rest_rotations": quat.normalize(quat.mul(turn[None], rest_rot)),
    }
    out = dict(item)
    for key, axis in _JOINT_KEYS.items():
        if key not in item:
            continue
        x = np.asarray(item[key])
        add = copies[key] if key in copies else np.take(x, src, axis=axis)
        out[key] = np.concatenate([x, add.astype(x.dtype)], axis=axis)
    return _retree(item, out, np.concatenate([parents, new_par]))


def resample_window(
    rotations: np.ndarray, offsets: np.ndarray, start: float, speed: float, frames: int
) -> tuple[np.ndarray, np.ndarray]:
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


_KEYS = ("mirror", "yaw_degrees", "speed", "prune", "graft")


@dataclass(frozen=True)
class MotionAugment:
    """What to draw per window. All off by default (``MotionAugment()`` changes nothing).

    Args:
        mirror: probability of reflecting the window (see the module docstring).
        yaw_degrees: the turn of heading is uniform in ``[-yaw_degrees, yaw_degrees]`` (180: all round; 0: none).
        speed: ``(low, high)`` range of the playback-speed factor, drawn log-uniformly (``(1, 1)``: none).
        prune: probability of removing leaves (:func:`prune_leaves`); their number is uniform in
            ``1 .. max(1, J // 4)`` for a tree of ``J`` joints.
        graft: probability of copying a limb (:func:`graft_limb`): the subtree of a uniformly drawn non-root joint
            whose subtree holds at most a third of the tree's joints, turned by a uniform angle about +Y.
    """

    mirror: float = 0.0
    yaw_degrees: float = 0.0
    speed: tuple[float, float] = (1.0, 1.0)
    prune: float = 0.0
    graft: float = 0.0

    def __post_init__(self):
        for name in ("mirror", "prune", "graft"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MotionAugment.{name} is a probability, got {getattr(self, name)}")
        if not 0.0 <= self.yaw_degrees <= 180.0:
            raise ValueError(f"MotionAugment.yaw_degrees must be in [0, 180], got {self.yaw_degrees}")
        lo, hi = (float(s) for s in self.speed)
        if not 0.0 < lo <= hi:
            raise ValueError(f"MotionAugment.speed must be (low, high) with 0 < low <= high, got {self.speed}")
        object.__setattr__(self, "speed", (lo, hi))

    @classmethod
    def from_config(cls, d: dict[str, Any] | None) -> MotionAugment | None:
        """From a config mapping (``{"mirror": 0.5, "yaw_degrees": 180, "speed": [0.8, 1.25], "prune": 0.3}``);
        None if empty."""
        if not d:
            return None
        unknown = sorted(set(d) - set(_KEYS))
        if unknown:
            raise ValueError(f"augment: unknown keys {unknown}; expected {', '.join(_KEYS)}")
        aug = cls(**{k: (tuple(v) if k == "speed" else float(v)) for k, v in d.items()})
        return aug if aug.active else None

    @property
    def active(self) -> bool:
        return self.mirror > 0 or self.yaw_degrees > 0 or self.speed != (1.0, 1.0) or self.prune > 0 or self.graft > 0

    def draw_speed(self, rng: np.random.Generator) -> float:
        lo, hi = self.speed
        return lo if lo == hi else float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    def crop(
        self, num_frames: int, window: int, speed: float, rng: np.random.Generator, random_start: bool = True
    ) -> tuple[float, float, int]:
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
        """Graft, prune, mirror and turn ``item`` (a window whose speed change, if any, is already applied)."""
        if self.graft > 0 and rng.random() < self.graft:
            j = len(item["parents"])
            sizes = subtree_sums(item["parents"], np.ones(j, dtype=np.int64))
            limbs = np.flatnonzero(sizes[1:] * 3 <= j) + 1
            if len(limbs):
                item = graft_limb(item, int(rng.choice(limbs)), float(rng.uniform(-math.pi, math.pi)))
        if self.prune > 0 and rng.random() < self.prune:
            item = prune_leaves(item, int(rng.integers(1, max(1, len(item["parents"]) // 4) + 1)), rng)
        if self.mirror > 0 and rng.random() < self.mirror:
            item = mirror(item)
        if self.yaw_degrees > 0:
            item = turn_heading(item, math.radians(rng.uniform(-self.yaw_degrees, self.yaw_degrees)))
        return item

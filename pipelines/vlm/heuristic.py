"""The offline judge: a heuristic from motion statistics and the rendered silhouettes, no service needed.

It stands in for the VLM so the pipeline runs anywhere; it is a heuristic, not a model, and it only sees
what these numbers say (``metrics`` of every verdict, also in the decision rows):

* ``silhouette_change``: over every view, one minus the mean IoU of the silhouette at each rendered frame
  with the silhouette at the first one (0: the image never changes);
* ``joint_motion``: the largest range of any joint's position relative to the root over the clip, as a
  fraction of the rest skeleton's extent (body motion, without the travel);
* ``travel``: the root's range over the clip, as a fraction of the extent;
* ``turn``: the largest angle (radians) any joint turns from its first-frame orientation;
* ``stretch``: the largest ratio of the posed skeleton's extent at any frame to the rest extent (a rig
  that explodes or collapses is broken);
* ``jitter``: the mean frame-to-frame joint acceleration over the mean speed (random shaking is high).

``static_or_broken`` when the clip barely moves (``silhouette_change < min_silhouette_change``,
``joint_motion < min_joint_motion``, ``travel < min_travel`` and ``turn < min_turn``), when it stretches beyond
``max_stretch`` (or below ``1 / max_stretch``), or when ``jitter > max_jitter``; ``dynamic_meaningful``
otherwise. The confidence grows with the distance from the nearest threshold. The category is left to the
category stage's heuristic (``category = None``).
"""

from __future__ import annotations

import time

import numpy as np

from mobjaverse import quat

from .judges import Judge, JudgeRequest, Verdict

VERSION = "heuristic_v1"


def silhouette_change(mask: np.ndarray | None) -> float:
    """``1 - mean IoU(frame m, frame 0)`` over views ``(K, M, S, S)`` and frames (0 for a single frame)."""
    if mask is None or mask.shape[1] < 2:
        return 0.0
    first = mask[:, :1]
    inter = (mask[:, 1:] & first).sum(axis=(2, 3))
    union = (mask[:, 1:] | first).sum(axis=(2, 3))
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    return float(1.0 - iou.mean())


def motion_features(clip) -> dict[str, float]:
    rot, pos = clip.world()  # (T, J, 4), (T, J, 3)
    extent = clip.skeleton.extent()
    rel = pos - pos[:, :1]
    joint_motion = float(np.ptp(rel, axis=0).max() / extent) if pos.shape[1] > 1 else 0.0
    travel = float(np.ptp(pos[:, 0], axis=0).max() / extent)
    turn = float(quat.angle_between(rot, rot[:1]).max())
    rest = float(np.ptp(clip.skeleton.rest_positions, axis=0).max()) if pos.shape[1] > 1 else 0.0
    if rest > 1e-9:  # a rig whose joints all coincide at rest has no size to compare with
        sizes = np.ptp(pos, axis=1).max(axis=1)
        stretch = float(min(1e3, max(sizes.max() / rest, rest / max(sizes.min(), 1e-3 * rest))))
    else:
        stretch = 1.0
    if len(pos) >= 3:
        vel = np.diff(pos, axis=0)
        acc = np.diff(vel, axis=0)
        speed = float(np.linalg.norm(vel, axis=-1).mean())
        jitter = float(np.linalg.norm(acc, axis=-1).mean() / speed) if speed > 1e-9 * extent else 0.0
    else:
        jitter = 0.0
    return {"joint_motion": joint_motion, "travel": travel, "turn": turn, "stretch": stretch, "jitter": jitter}


class OfflineJudge(Judge):
    """The heuristic of the module docstring; thresholds from the stage's ``judge_options``."""

    name = "offline"
    model = VERSION
    prompt_version = VERSION

    def __init__(
        self,
        min_silhouette_change: float = 0.02,
        min_joint_motion: float = 0.05,
        min_travel: float = 0.1,
        min_turn: float = 0.2,
        max_stretch: float = 3.0,
        max_jitter: float = 1.9,
    ):
        self.min_sil, self.min_motion, self.min_travel = min_silhouette_change, min_joint_motion, min_travel
        self.min_turn = min_turn
        self.max_stretch, self.max_jitter = max_stretch, max_jitter
        # the thresholds are part of what decides: they version the verdicts
        self.prompt_version = (
            f"{VERSION}:{min_silhouette_change:g}/{min_joint_motion:g}/{min_travel:g}/"
            f"{min_turn:g}/{max_stretch:g}/{max_jitter:g}"
        )

    def judge(self, request: JudgeRequest) -> Verdict:
        t0 = time.perf_counter()
        f = motion_features(request.clip)
        f["silhouette_change"] = silhouette_change(request.mask)
        reasons, margins = [], []
        moving = f["silhouette_change"] >= self.min_sil or f["joint_motion"] >= self.min_motion
        if not moving and f["travel"] < self.min_travel and f["turn"] < self.min_turn:
            reasons.append(
                f"static: silhouette changes {f['silhouette_change']:.3f} (< {self.min_sil:g}), joints "
                f"move {f['joint_motion']:.3f} of the extent (< {self.min_motion:g}), turn "
                f"{f['turn']:.3f} rad (< {self.min_turn:g})"
            )
        if f["stretch"] > self.max_stretch:
            reasons.append(f"broken: the skeleton's size changes {f['stretch']:.2f}x (> {self.max_stretch:g}x)")
        if f["jitter"] > self.max_jitter:
            reasons.append(f"broken: jittery motion, acceleration/speed {f['jitter']:.2f} (> {self.max_jitter:g})")
        margins.append(abs(np.log((f["silhouette_change"] + 1e-4) / self.min_sil)))
        margins.append(abs(np.log(f["stretch"] / self.max_stretch)))
        conf = float(np.clip(0.5 + 0.25 * min(margins), 0.5, 0.99))
        if reasons:
            label, rationale = "static_or_broken", "; ".join(reasons)
        else:
            label = "dynamic_meaningful"
            rationale = (
                f"moves: silhouette changes {f['silhouette_change']:.3f}, joints move "
                f"{f['joint_motion']:.3f} and travel {f['travel']:.3f} of the extent, turn {f['turn']:.2f} "
                "rad"
            )
        return Verdict(
            request.clip_id,
            self.name,
            self.model,
            self.prompt_version,
            label,
            conf,
            rationale,
            None,
            None,
            1,
            time.perf_counter() - t0,
            metrics=f,
        )

"""Scale plausibility: flag the clips whose size in metres is implausible, and those whose unit was guessed.

Runs after ``categories`` (it needs the label) on standardised clips: sizes in metres come back through the
scale ``standardise`` stored (``meta["standardise"]["scale"]``), so they are the sizes the ingest read. A
clip is never changed or dropped here; each finding is a decision row (kept, unchanged) that a user filters
on to find and fix the clips (a rerun of ingest with ``--units PATTERN=UNIT``):

- ``implausible_scale``: a biped whose rest skeleton is outside ``biped_min_m`` to ``biped_max_m`` tall, or
  any rig with a bone shorter than ``min_bone_m`` or longer than ``max_bone_m`` (bones of length zero, such
  as the CMU skeleton's hip joints, are co-located joints by design and not counted). The message carries
  the reader's unit evidence where it has any.
- ``units_guessed``: otherwise, a clip whose reader guessed its unit (``meta["units_auto"]``, BVH), with the
  evidence (rule, measured size) as message and the height it would have in each unit as metrics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobjaverse.data import Clip

from ..base import Decision, Stage


def rest_sizes_m(clip: Clip) -> tuple[float, np.ndarray]:
    """Rest-skeleton height and bone lengths ``(J-1,)`` in metres, undoing ``standardise``'s scale."""
    scale = float((clip.meta.get("standardise") or {}).get("scale", 1.0)) or 1.0
    s = clip.skeleton
    p = s.rest_positions.astype(np.float64) / scale
    bones = np.linalg.norm(p[1:] - p[s.parents[1:]], axis=-1) if s.num_joints > 1 else np.zeros(0)
    return float(np.ptp(p[:, 1])), bones


@dataclass
class CheckScale(Stage):
    """Warn about implausible sizes and guessed units (decision rows only; clips pass unchanged).

    Attributes:
        biped_min_m: shortest plausible biped (rest skeleton height, metres).
        biped_max_m: tallest plausible biped.
        min_bone_m: shorter non-zero bones are implausible (0.1 mm).
        max_bone_m: longer bones are implausible (100 m).
    """

    name = "check_scale"
    biped_min_m: float = 0.3
    biped_max_m: float = 3.0
    min_bone_m: float = 1e-4
    max_bone_m: float = 100.0

    def process(self, clip: Clip):
        height, bones = rest_sizes_m(clip)
        bones = bones[bones > 1e-9 * max(1.0, float(bones.max(initial=0.0)))]
        problems = []
        if clip.meta.get("category") == "biped" and not self.biped_min_m <= height <= self.biped_max_m:
            problems.append(f"a biped {height:.3g} m tall (plausible: {self.biped_min_m}-{self.biped_max_m} m)")
        if len(bones) and bones.min() < self.min_bone_m:
            shortest = f"shortest plausible {self.min_bone_m * 1e3:g} mm"
            problems.append(f"a bone {bones.min() * 1e3:.3g} mm long ({shortest})")
        if len(bones) and bones.max() > self.max_bone_m:
            problems.append(f"a bone {bones.max():.3g} m long (longest plausible {self.max_bone_m:g} m)")
        evidence = clip.meta.get("units_evidence") or {}
        guessed = bool(clip.meta.get("units_auto"))
        unit = clip.meta.get("units")
        metrics = {
            "height_m": height,
            "min_bone_m": float(bones.min(initial=0.0)),
            "max_bone_m": float(bones.max(initial=0.0)),
        }
        metrics.update({f"height_m_if_{u}": float(h) for u, h in (evidence.get("height_m_if") or {}).items()})
        how = f"units {unit} ({'guessed' if guessed else 'given'}: {evidence['rule']})" if evidence.get("rule") else ""
        if problems:
            msg = "; ".join(problems) + (f"; {how}" if how else "")
            return clip, Decision(clip.clip_id, True, False, "implausible_scale", msg, metrics)
        if guessed:
            return clip, Decision(clip.clip_id, True, False, "units_guessed", f"{height:.3g} m tall; {how}", metrics)
        return clip, None

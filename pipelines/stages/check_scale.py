"""Scale plausibility: flag the rigs whose size in metres is implausible, and those whose unit was guessed.

Runs after ``categories`` (it needs the label) on standardised clips. A rig (its asset, or its asset and rig hash
where one asset holds several skeletons: :func:`~mobjaverse_pipelines.stages.categories.rig_groups`) is judged
**once**, in the plan, from its first clip's rest skeleton, label and unit evidence; the finding is written to
every clip of the rig, so a source 100x too large is flagged in all its clips. Sizes in metres come back through
the scale ``standardise`` stored (``meta["standardise"]["scale"]``), so they are the sizes the ingest read. A
clip is never changed or dropped here; each finding is a decision row (kept, unchanged) that a user filters on
to find and fix the clips (a rerun of ingest with ``--units PATTERN=UNIT``):

- ``implausible_scale``: a rig whose rest skeleton is outside the plausible height of its category
  (:data:`PLAUSIBLE_M`: a biped 0.3 to 3 m tall, a quadruped 0.05 to 6 m, ...; ``others`` has no bound), or
  any rig with a bone shorter than ``min_bone_m`` or longer than ``max_bone_m`` (bones of length zero, such
  as the CMU skeleton's hip joints, are co-located joints by design and not counted). The message carries
  the reader's unit evidence where it has any, and the rig with its clip count.
- ``units_guessed``: otherwise, a rig whose reader guessed its unit (``meta["units_auto"]``, BVH), with the
  evidence (rule, measured size) as message and the height it would have in each unit as metrics.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from mobjaverse.data import Clip, InvalidData
from mobjaverse.shards import system_memory_pool

from ..base import DatasetStage, DatasetView, Decision
from .categories import rig_groups

log = logging.getLogger(__name__)

#: clips of a rig the plan tries to read before it gives up judging the rig (each unreadable one is dropped
#: by the stage anyway)
READ_TRIES = 8
#: rigs of one piece of the plan's work on the run's workers
PIECE_RIGS = 64

#: category -> plausible (lowest, tallest) rest-skeleton height in metres; for the legless body plans that lie
#: along the ground (serpentine, aquatic) the bound is on the largest side, not the height
PLAUSIBLE_M: dict[str, tuple[float, float]] = {
    "biped": (0.3, 3.0),
    "quadruped": (0.05, 6.0),
    "avian": (0.03, 3.0),
    "hexapod": (0.002, 3.0),
    "octopod": (0.002, 5.0),
    "serpentine": (0.05, 30.0),
    "aquatic": (0.01, 40.0),
}
LENGTHWISE = ("serpentine", "aquatic")


def rest_sizes_m(clip: Clip) -> tuple[float, np.ndarray]:
    """Rest-skeleton height and bone lengths ``(J-1,)`` in metres, undoing ``standardise``'s scale."""
    scale = float((clip.meta.get("standardise") or {}).get("scale", 1.0)) or 1.0
    s = clip.skeleton
    p = s.rest_positions.astype(np.float64) / scale
    bones = np.linalg.norm(p[1:] - p[s.parents[1:]], axis=-1) if s.num_joints > 1 else np.zeros(0)
    return float(np.ptp(p[:, 1])), bones


def _judge_rigs(work) -> dict[str, list]:
    """The findings on a piece of rigs (in a worker or in the driver), each judged on its first clip that reads:
    ``rig -> [reason, message, metrics]`` for the rigs with one, in the piece's order."""
    stage, clips, piece = work
    out: dict[str, list] = {}
    for name, count, positions in piece:
        clip = None
        for pos in positions:
            try:
                clip = clips.clip(int(pos))
                break
            except InvalidData as e:  # a clip the stage would drop anyway: the rig is judged on the next
                log.info("check_scale: rig %s: clip at %d unreadable (%s)", name, pos, e)
        d = None if clip is None else stage.judge(clip)
        if d is not None:
            out[name] = [d.reason, f"{d.message}; rig {name} ({count} clips, judged on {d.item_id})", d.metrics]
    return out


def rest_length_m(clip: Clip) -> float:
    """The rest skeleton's largest side in metres."""
    scale = float((clip.meta.get("standardise") or {}).get("scale", 1.0)) or 1.0
    return float(np.ptp(clip.skeleton.rest_positions.astype(np.float64), axis=0).max() / scale)


@dataclass
class CheckScale(DatasetStage):
    """Warn about implausible sizes and guessed units, judged once per rig (decision rows only; clips pass
    unchanged).

    Attributes:
        biped_min_m: shortest plausible biped (rest skeleton height, metres).
        biped_max_m: tallest plausible biped.
        min_bone_m: shorter non-zero bones are implausible (0.1 mm).
        max_bone_m: longer bones are implausible (100 m).
        plausible_m: ``category -> [lowest, tallest]`` for the other categories (metres; merged over
            :data:`PLAUSIBLE_M`, whose biped entry the two biped options set).
    """

    name = "check_scale"
    changes_columns = ()  # decision rows only
    plan_columns = ("asset_id", "topology_hash")  # and one clip of each rig, through view.clips()
    biped_min_m: float = 0.3
    biped_max_m: float = 3.0
    min_bone_m: float = 1e-4
    max_bone_m: float = 100.0
    plausible_m: dict[str, list[float]] = field(default_factory=dict)

    def __post_init__(self):
        super().__post_init__()
        self._findings: dict[str, list] | None = None
        self._by_asset: dict[str, list[str]] = {}

    def bounds(self, category: str | None) -> tuple[float, float] | None:
        ranges = {**PLAUSIBLE_M, **{k: tuple(v) for k, v in self.plausible_m.items()}}
        ranges["biped"] = (self.biped_min_m, self.biped_max_m)
        return ranges.get(category or "")

    def judge(self, clip: Clip) -> Decision | None:
        """The finding on the rig of ``clip`` from this clip's rest skeleton, label and unit evidence."""
        height, bones = rest_sizes_m(clip)
        bones = bones[bones > 1e-9 * max(1.0, float(bones.max(initial=0.0)))]
        problems = []
        cat = clip.meta.get("category")
        bound = self.bounds(cat)
        if bound is not None:
            size, what = (rest_length_m(clip), "long") if cat in LENGTHWISE else (height, "tall")
            if not bound[0] <= size <= bound[1]:
                problems.append(f"a {cat} {size:.3g} m {what} (plausible: {bound[0]:g}-{bound[1]:g} m)")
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
            return Decision(clip.clip_id, True, False, "implausible_scale", msg, metrics)
        if guessed:
            return Decision(clip.clip_id, True, False, "units_guessed", f"{height:.3g} m tall; {how}", metrics)
        return None

    def plan(self, view: DatasetView) -> dict:
        if len(view) == 0:
            return {"rigs": {}, "clips": 0}
        with system_memory_pool():
            assets, hashes = view.reader.read_column("asset_id"), view.reader.read_column("topology_hash")
            names, codes = rig_groups(assets, hashes)
        counts = np.bincount(codes, minlength=len(names))
        order = np.argsort(codes, kind="stable")  # positions grouped by rig, each group in dataset order
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        # the rigs in pieces on the run's workers; each clip as the stages fused before hand it on (categories'
        # label). Results come back in order, so the plan lists the rigs as one pass over them would
        work, clips = [], view.clips()
        for a in range(0, len(names), PIECE_RIGS):
            piece = [
                (names[k], int(counts[k]), order[starts[k] : starts[k] + min(int(counts[k]), READ_TRIES)].tolist())
                for k in range(a, min(a + PIECE_RIGS, len(names)))
            ]
            work.append((self, clips, piece))
        rigs: dict[str, list] = {}
        for part in view.map(_judge_rigs, work):
            rigs.update(part)
        return {"rigs": rigs, "clips": int(len(codes)), "rigs_judged": len(names)}

    def planned_drops(self, plan):
        return []

    def prepare(self, plan):
        self._findings = plan["rigs"]
        self._by_asset: dict[str, list[str]] = {}
        for name in self._findings:
            self._by_asset.setdefault(name.split("#", 1)[0], []).append(name)

    def process(self, clip: Clip):
        if self._findings is None:  # outside a run: the clip is its own rig
            return clip, self.judge(clip)
        # a rig is named by its asset, or by asset and topology where the asset holds several (rig_groups)
        found = self._findings.get(clip.asset_id)
        if found is None and any(k.startswith(f"{clip.asset_id}#") for k in self._by_asset.get(clip.asset_id, ())):
            found = self._findings.get(f"{clip.asset_id}#{clip.skeleton.topology_hash}")
        if found is None:
            return clip, None
        reason, message, metrics = found
        return clip, Decision(clip.clip_id, True, False, reason, message, dict(metrics))

"""VLM semantic filter (the paper's Sec. 3.1, stage 3): render each clip and ask a judge whether it is
"Dynamic and Meaningful" or "Static or Broken".

Per clip: K views x M frames are rendered (:mod:`mobjaverse.render`, the clip's asset posed by LBS, or bone
capsules), and the judge (:mod:`mobjaverse_pipelines.vlm`) answers from the images (a contact sheet, or one image per
frame: the judge's ``images`` option) and, for the offline judge, the motion. Every verdict goes to the
``vlm_verdicts`` table (:mod:`mobjaverse_pipelines.vlm.store`), so a rerun or a resumed run never asks twice for the
same (clip, judge, prompt version). The rows of one Parquet row group are judged together, so the
OpenAI-compatible judge keeps its ``concurrency`` requests in flight.

Outcomes (reason codes of the decision rows):

* ``dynamic_meaningful``: kept; ``clip.meta["vlm"]`` holds the verdict (label, confidence, judge, model,
  prompt version, category), no decision row;
* ``vlm_static_or_broken``: dropped, the judge's rationale as the message (kept instead, flagged
  ``needs_review``, when its confidence is below ``min_drop_confidence``: reason ``vlm_low_confidence``);
* ``vlm_unparseable``: the judge's answers never fit the schema: kept, ``needs_review`` set (the review
  app lists them), recorded so it is not asked again;
* ``vlm_error`` / ``vlm_budget_exhausted``: the service failed after its retries, or the request budget
  ran out: kept, ``needs_review`` set, not recorded (a rerun asks again);
* ``render_failed``: the clip could not be rendered: kept, ``needs_review`` set.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mobjaverse import records
from mobjaverse.data import Clip, InvalidData
from mobjaverse_schemas import layout

from ..base import Decision, Stage

log = logging.getLogger(__name__)


@dataclass
class VlmFilter(Stage):
    """Options (YAML):

    Attributes:
        judge: ``offline`` (the heuristic, default) or ``openai`` (any OpenAI-compatible server).
        judge_options: the judge's options: for ``openai`` ``base_url``, ``model``, ``api_key_env``,
            ``concurrency``, ``timeout_s``, ``max_retries``, ``backoff_s``, ``request_budget``, ``images``
            (``grid`` or ``frames``), ``prompt`` ...; for ``offline`` its thresholds.
        views, frames, size: the renders shown to the judge; ``backend``: ``pyrender`` or ``workbench``.
        min_drop_confidence: a ``static_or_broken`` verdict below this is kept and sent to review.
        verdicts_dir: the verdict store (default ``<curated>/vlm_verdicts``; relative paths from the curated folder).
    """

    name = "vlm_filter"
    judge: str = "offline"
    judge_options: dict[str, Any] = field(default_factory=dict)
    views: int = 4
    frames: int = 4
    size: int = 192
    backend: str = "pyrender"
    elevation_deg: float = 15.0
    min_drop_confidence: float = 0.0
    verdicts_dir: str | None = None

    def _verdicts_folder(self, run_dir: Path) -> Path:
        folder = Path(self.verdicts_dir) if self.verdicts_dir else Path(layout.VERDICTS_DIR)
        return folder if folder.is_absolute() else Path(run_dir) / folder

    def needs(self) -> dict[str, str]:
        from mobjaverse.render import backend_needs

        return backend_needs(self.backend)  # every judge is shown renders

    def outside_dirs(self, run_dir: Path) -> list[Path]:
        return [self._verdicts_folder(run_dir)]

    def setup(self, context) -> None:
        super().setup(context)
        from mobjaverse.render import RenderOptions
        from mobjaverse.render.batch import AssetLookup

        from ..vlm.judges import make_judge
        from ..vlm.store import VerdictStore

        self._judge = make_judge(self.judge, self.judge_options)
        self._store = VerdictStore(self._verdicts_folder(context.run_dir), writer=context.stage_dir.name)
        self._assets = AssetLookup([context.source_dir])
        self._options = RenderOptions(
            views=self.views, frames=self.frames, size=self.size, mask=True, elevation_deg=self.elevation_deg
        )
        self._backend = None

    def _render(self, clip: Clip):
        from mobjaverse.render import render_clip, shared_backend

        if self._backend is None:
            self._backend = shared_backend(self.backend)
        return render_clip(clip, self._assets.get(clip.asset_id), self._options, self._backend)

    # -- the loop ------------------------------------------------------------------------------------
    def process_batch(self, rows: Iterable[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        from ..vlm.judges import JudgeRequest

        clips: list[Clip] = []
        for row in rows:
            self.counts["in"] += 1
            try:
                clips.append(self.row_to_clip(row))
            except InvalidData as e:
                self._decide(Decision(str(row.get("clip_id")), False, False, e.reason, e.message))
        verdicts: dict[str, Any] = {}
        requests = []
        j = self._judge
        for clip in clips:
            cached = self._store.get(clip.clip_id, j.name, j.prompt_version)
            if cached is not None:
                verdicts[clip.clip_id] = cached
                self.counts["cached"] += 1
                continue
            try:
                res = self._render(clip)
            except Exception as e:  # a clip that cannot be drawn is kept for a person to look at
                log.warning("vlm_filter: render failed for %s: %s", clip.clip_id, e)
                verdicts[clip.clip_id] = ("render_failed", f"{type(e).__name__}: {e}")
                continue
            requests.append(JudgeRequest(clip, res.rgb, res.mask))
        try:
            for v in j.judge_many(requests, on_verdict=self._store.add):
                verdicts[v.clip_id] = v
        except Exception as e:  # a judge bug must not lose the batch: every unjudged clip goes to review
            log.warning("vlm_filter: judge failed on a batch: %s", e, exc_info=True)
            for r in requests:
                verdicts.setdefault(r.clip_id, ("vlm_error", f"{type(e).__name__}: {e}"))
        self._store.compact()  # this batch's answers become a Parquet shard of the verdict table
        for clip in clips:
            out = self._apply(clip, verdicts[clip.clip_id])
            if out is not None:
                self.counts["kept"] += 1
                yield records.clip_to_row(out)

    def _decide(self, d: Decision) -> None:
        self.decisions.append(d)
        self.counts[("changed:" if d.kept else "dropped:") + d.reason] += 1

    def _apply(self, clip: Clip, v) -> Clip | None:
        if isinstance(v, tuple):  # (reason, message): rendering or the judge itself failed
            reason, message = v
            self._decide(Decision(clip.clip_id, True, True, reason, message))
            return clip.replace(meta_update={"vlm": {"label": reason}, "needs_review": True})
        info = {
            "label": v.label,
            "confidence": v.confidence,
            "judge": v.judge,
            "model": v.model,
            "prompt_version": v.prompt_version,
            "category": v.category,
            "rationale": v.rationale,
        }
        metrics = {**v.metrics, **({"confidence": v.confidence} if v.confidence is not None else {})}
        if v.label == "dynamic_meaningful":
            return clip.replace(meta_update={"vlm": info})
        if v.label == "static_or_broken":
            if (v.confidence or 0.0) >= self.min_drop_confidence:
                self._decide(Decision(clip.clip_id, False, False, "vlm_static_or_broken", v.rationale, metrics))
                return None
            self._decide(Decision(clip.clip_id, True, True, "vlm_low_confidence", v.rationale, metrics))
            return clip.replace(meta_update={"vlm": info, "needs_review": True})
        # vlm_unparseable, vlm_error, vlm_budget_exhausted
        self._decide(Decision(clip.clip_id, True, True, v.label, v.rationale, metrics))
        return clip.replace(meta_update={"vlm": info, "needs_review": True})

"""Judges behind one interface: a clip's renders (and motion) in, a :class:`Verdict` out.

* ``offline`` (:class:`~mobjaverse_pipelines.vlm.heuristic.OfflineJudge`, the default): motion statistics and the
  rendered silhouettes' change over time; a documented heuristic that needs no service.
* ``openai`` (:class:`~mobjaverse_pipelines.vlm.openai_judge.OpenAIJudge`): any OpenAI-compatible chat-completions
  server (a hosted API, vLLM, Ollama, llama.cpp), images sent as ``image_url`` data URLs.

:meth:`Judge.judge_many` takes a list of requests and returns their verdicts in order, running as many at
once as the judge allows, and calls ``on_verdict`` as each one arrives (so the caller can store it before
the next; a killed run loses no answer it already paid for).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from mobjaverse.data import Clip

PROMPTS = "mobjaverse_pipelines.vlm.prompts"


@dataclass(frozen=True)
class Prompt:
    """A prompt template from ``pipelines/vlm/prompts/<name>.md``; ``version`` is ``<name>:<sha256[:8]>``."""

    name: str
    text: str

    @property
    def version(self) -> str:
        return f"{self.name}:{hashlib.sha256(self.text.encode()).hexdigest()[:8]}"

    def render(self, **values: Any) -> str:
        out = self.text
        for k, v in values.items():
            out = out.replace("{" + k + "}", str(v))
        return out


def load_prompt(name: str = "filter_v1") -> Prompt:
    if not name.replace("_", "").isalnum():
        raise ValueError(f"prompt name {name!r} must be a plain identifier")
    try:
        text = resources.files(PROMPTS).joinpath(f"{name}.md").read_text()
    except FileNotFoundError:
        raise ValueError(f"no prompt {name!r} in pipelines/vlm/prompts/") from None
    return Prompt(name, text)


@dataclass
class JudgeRequest:
    """One clip to judge: its renders ``rgb (K, M, S, S, 3)``, silhouettes ``mask (K, M, S, S)``, the clip."""

    clip: Clip
    rgb: np.ndarray
    mask: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def clip_id(self) -> str:
        return self.clip.clip_id


@dataclass
class Verdict:
    """One row of the ``vlm_verdicts`` table (``mobjaverse_schemas.VLM_VERDICTS_SCHEMA``).

    ``label`` is ``dynamic_meaningful``, ``static_or_broken`` or ``vlm_unparseable``; a verdict with
    ``final = False`` (the service failed or the budget ran out) is not stored, so a rerun asks again.
    """

    clip_id: str
    judge: str
    model: str
    prompt_version: str
    label: str
    confidence: float | None = None
    rationale: str = ""
    category: str | None = None
    raw_answer: str | None = None
    attempts: int = 1
    elapsed_s: float = 0.0
    created_at: float = field(default_factory=time.time)
    metrics: dict[str, float] = field(default_factory=dict)
    final: bool = True

    def to_row(self) -> dict[str, Any]:
        import datetime as dt

        return {
            "clip_id": self.clip_id,
            "judge": self.judge,
            "model": self.model,
            "prompt_version": self.prompt_version,
            "label": self.label,
            "confidence": self.confidence,
            "rationale": self.rationale,
            "category": self.category,
            "raw_answer": self.raw_answer,
            "attempts": int(self.attempts),
            "elapsed_s": float(self.elapsed_s),
            "created_at": dt.datetime.fromtimestamp(self.created_at, dt.UTC),
            "metrics": sorted((str(k), float(v)) for k, v in self.metrics.items()),
        }

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> Verdict:
        created = row.get("created_at")
        ts = created.timestamp() if hasattr(created, "timestamp") else float(created or 0)
        metrics = row.get("metrics") or []
        metrics = dict(metrics.items() if isinstance(metrics, dict) else metrics)
        return cls(
            row["clip_id"],
            row["judge"],
            row["model"],
            row["prompt_version"],
            row["label"],
            row.get("confidence"),
            row.get("rationale") or "",
            row.get("category"),
            row.get("raw_answer"),
            int(row.get("attempts") or 1),
            float(row.get("elapsed_s") or 0.0),
            ts,
            metrics,
        )


class Judge:
    """A judge: ``name``, ``model`` and ``prompt_version`` key its verdicts in the cache."""

    name = "judge"
    model = ""
    prompt_version = ""

    def judge(self, request: JudgeRequest) -> Verdict:
        raise NotImplementedError

    def judge_many(
        self, requests: list[JudgeRequest], on_verdict: Callable[[Verdict], None] | None = None
    ) -> list[Verdict]:
        out = []
        for r in requests:
            v = self.judge(r)
            if on_verdict is not None:
                on_verdict(v)
            out.append(v)
        return out

    def close(self) -> None:
        pass


JUDGES = {
    "offline": "mobjaverse_pipelines.vlm.heuristic:OfflineJudge",
    "openai": "mobjaverse_pipelines.vlm.openai_judge:OpenAIJudge",
}


def make_judge(kind: str, options: dict[str, Any] | None = None) -> Judge:
    """A judge by name with its options (from the stage's YAML ``judge_options``)."""
    if kind not in JUDGES:
        raise ValueError(f"unknown judge {kind!r}; known: {sorted(JUDGES)}")
    from importlib import import_module

    module, cls = JUDGES[kind].split(":")
    return getattr(import_module(module), cls)(**(options or {}))

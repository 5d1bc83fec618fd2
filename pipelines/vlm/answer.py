"""The judge's answer schema and its parser: a JSON object with a label, a confidence, a category and a rationale.

Models wrap JSON in prose or Markdown fences; :func:`parse_answer` takes the first balanced ``{...}`` that
parses, checks every field against the schema and raises :class:`Unparseable` naming what is wrong, so the
judge can ask again and finally record ``vlm_unparseable`` (never a guessed label).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from mobjaverse.synthetic import CATEGORIES

LABELS = ("dynamic_meaningful", "static_or_broken")
UNPARSEABLE = "vlm_unparseable"
MAX_RATIONALE = 1000


class Unparseable(ValueError):
    """An answer that does not fit the schema (the message says why)."""


@dataclass(frozen=True)
class Answer:
    label: str
    confidence: float
    rationale: str
    category: str | None = None


def _objects(text: str):
    """Every balanced ``{...}`` substring, in order (strings and escapes respected)."""
    for start in (i for i, ch in enumerate(text) if ch == "{"):
        depth, in_str, esc = 0, False, False
        for j in range(start, len(text)):
            ch = text[j]
            if in_str:
                esc = (ch == "\\") and not esc
                if ch == '"' and not esc:
                    in_str = False
                continue
            if ch == '"':
                in_str, esc = True, False
            elif ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
                if depth == 0:
                    yield text[start : j + 1]
                    break


def parse_answer(text: str | None) -> Answer:
    """The :class:`Answer` in a model's reply, or :class:`Unparseable`."""
    if not text or not text.strip():
        raise Unparseable("empty answer")
    obj = None
    for cand in _objects(text):
        try:
            parsed = json.loads(cand)
        except ValueError:
            continue
        if isinstance(parsed, dict) and "label" in parsed:
            obj = parsed
            break
    if obj is None:
        raise Unparseable(f"no JSON object with a label in {text[:120]!r}")
    label = str(obj.get("label", "")).strip().lower().replace(" ", "_")
    if label not in LABELS:
        raise Unparseable(f"label {obj.get('label')!r} is not one of {LABELS}")
    try:
        conf = float(obj.get("confidence", 0.5))
    except (TypeError, ValueError):
        raise Unparseable(f"confidence {obj.get('confidence')!r} is not a number") from None
    if not 0.0 <= conf <= 1.0:
        raise Unparseable(f"confidence {conf} is outside [0, 1]")
    cat = obj.get("category")
    cat = None if cat is None else str(cat).strip().lower()
    if cat is not None and cat not in CATEGORIES:
        cat = None  # a body plan outside the eight is ignored, not fatal: the heuristic decides then
    rationale = str(obj.get("rationale", "")).strip()[:MAX_RATIONALE]
    return Answer(label, conf, rationale, cat)

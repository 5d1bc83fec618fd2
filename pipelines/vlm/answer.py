"""The judge's answer schema and its parser: a JSON object with a label, a confidence, a category and a rationale.

Models wrap JSON in prose or Markdown fences; :func:`parse_answer` takes the first balanced ``{...}`` that
parses and holds a label (in time linear in the reply's length, whatever its braces or nesting), checks every
field against the schema and raises :class:`Unparseable` naming what is wrong, so the judge can ask again and
finally record ``vlm_unparseable`` (never a guessed label).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

from mobjaverse_schemas import CATEGORIES

LABELS = ("dynamic_meaningful", "static_or_broken")
UNPARSEABLE = "vlm_unparseable"
MAX_RATIONALE = 1000
#: an answer is looked for in this many leading characters of a reply (``max_tokens`` keeps real ones far shorter)
MAX_ANSWER_CHARS = 256 << 10


class Unparseable(ValueError):
    """An answer that does not fit the schema (the message says why)."""


@dataclass(frozen=True)
class Answer:
    label: str
    confidence: float
    rationale: str
    category: str | None = None


#: how deep inside braces that are not JSON a candidate object is still looked for
_MAX_NEST = 4
#: how many ``{"`` positions the fallback scan tries when the brace structure finds no answer
_MAX_FALLBACK = 32


def _spans(text: str) -> list[tuple[int, int, list]]:
    """The balanced ``{...}`` spans of ``text`` as a forest of ``(start, end, children)``, in one pass.

    Braces inside JSON strings (inside an open brace) do not count. An unclosed ``{`` gives no span; what it
    enclosed is promoted to the level above.
    """
    roots: list = []
    stack: list[tuple[int, list]] = []
    in_str = False
    skip = -1  # the position of a character escaped by a backslash inside a string
    for m in re.finditer(r'[{}"\\]', text):
        ch, j = m.group(), m.start()
        if j == skip:
            continue
        if in_str:
            if ch == "\\":
                skip = j + 1
            elif ch == '"':
                in_str = False
            continue
        if ch == "{":
            stack.append((j, []))
        elif ch == "}" and stack:
            start, kids = stack.pop()
            (stack[-1][1] if stack else roots).append((start, j + 1, kids))
        elif ch == '"' and stack:
            in_str = True
    for _, kids in stack:  # unclosed braces: their balanced contents stand on their own
        roots.extend(kids)
    roots.sort(key=lambda node: node[0])
    return roots


def _first_labelled(value) -> dict | None:
    """The first dict holding ``label`` in document order (pre-order), without recursion."""
    todo = [value]
    while todo:
        v = todo.pop()
        if isinstance(v, dict):
            if "label" in v:
                return v
            todo.extend(reversed(list(v.values())))
        elif isinstance(v, list):
            todo.extend(reversed(v))
    return None


def _loads(text: str):
    try:
        return json.loads(text)
    except (ValueError, RecursionError):  # a reply nested deeper than the decoder goes is not an answer
        return None


def _find(text: str) -> dict | None:
    """The first JSON object holding ``label`` in ``text``, in time linear in its length.

    Each top-level balanced span is decoded once; only when it is not JSON are the spans inside it tried, down
    to :data:`_MAX_NEST` levels, so every character is decoded a bounded number of times.
    """
    todo = [(node, 0) for node in reversed(_spans(text))]
    while todo:
        (start, end, kids), level = todo.pop()
        parsed = _loads(text[start:end])
        if parsed is not None:
            found = _first_labelled(parsed)
            if found is not None:
                return found
            continue
        if level < _MAX_NEST:
            todo.extend((kid, level + 1) for kid in reversed(kids))
    # prose with a stray quote can hide an object from the brace scan: decode from a few ``{"`` directly
    decoder = json.JSONDecoder()
    for k, m in enumerate(re.finditer(r'\{\s*"', text)):
        if k >= _MAX_FALLBACK:
            break
        try:
            parsed, _ = decoder.raw_decode(text, m.start())
        except (ValueError, RecursionError):
            continue
        found = _first_labelled(parsed)
        if found is not None:
            return found
    return None


def parse_answer(text: str | None) -> Answer:
    """The :class:`Answer` in a model's reply, or :class:`Unparseable`."""
    if not isinstance(text, str):
        raise Unparseable(f"the answer is a {type(text).__name__}, not text")
    if not text.strip():
        raise Unparseable("empty answer")
    obj = _find(text[:MAX_ANSWER_CHARS])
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

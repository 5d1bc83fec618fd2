"""Judges for the vlm_filter stage: the offline heuristic and an OpenAI-compatible client (see docs/vlm.md)."""

from .answer import LABELS, UNPARSEABLE, Answer, Unparseable, parse_answer
from .judges import JUDGES, Judge, JudgeRequest, Prompt, Verdict, load_prompt, make_judge
from .store import VerdictStore, read_verdicts

__all__ = [
    "JUDGES",
    "LABELS",
    "UNPARSEABLE",
    "Answer",
    "Judge",
    "JudgeRequest",
    "Prompt",
    "Unparseable",
    "Verdict",
    "VerdictStore",
    "load_prompt",
    "make_judge",
    "parse_answer",
    "read_verdicts",
]

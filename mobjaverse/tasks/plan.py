"""The task plan: what a run is made of, fixed the first time and checked on every rerun.

A stage's plan (its inputs and the options that change its output) is saved once, atomically, before any
task runs. A rerun into the same folder compares its own plan with the saved one: equal, it resumes;
different, it stops with a clear error instead of mixing two runs' outputs.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from .atomic import read_json, write_json_atomic

T = TypeVar("T")


class PlanMismatch(ValueError):
    """The folder holds a run of other inputs or options."""


def jsonable(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples become lists, keys strings), for comparisons."""
    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def check_plan(path: Path, plan: dict[str, Any], what: str) -> bool:
    """Save ``plan`` at ``path``, or check it equals the saved one. True when a saved plan was found.

    Raises:
        PlanMismatch: the saved plan differs (``what`` names the folder in the message).
    """
    path = Path(path)
    if path.is_file():
        try:
            saved = read_json(path)
        except ValueError:
            saved = None  # torn by a kill before the atomic rename existed: rewrite it
        if saved is not None:
            if saved != jsonable(plan):
                raise PlanMismatch(
                    f"{what} holds a run of other inputs or options; use an empty folder "
                    f"(or the same inputs and options to resume)"
                )
            return True
    write_json_atomic(path, plan)
    return False


def chunks(items: Sequence[T], size: int) -> list[list[T]]:
    """``items`` in consecutive runs of ``size`` (the last one shorter)."""
    if size < 1:
        raise ValueError(f"task size must be >= 1, got {size}")
    return [list(items[k : k + size]) for k in range(0, len(items), size)]

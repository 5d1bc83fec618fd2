"""A stage for tests: kills its own process on the clips it is told to (think: a segfault in native code)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from mobjaverse_pipelines import Filter


@dataclass
class CrashOn(Filter):
    name = "crash_on"
    clip_ids: list = field(default_factory=list)

    def keep(self, clip):
        if clip.clip_id in self.clip_ids:
            os._exit(3)
        return True


def square_or_exit(x: int) -> int:
    """A plan piece for tests: ``x * x``, or the death of its process for a negative ``x``."""
    if x < 0:
        os._exit(3)
    return x * x

"""Per-file unit overrides for ingest: ``PATTERN=UNIT`` rules, first match wins.

Most formats state their unit (glTF is metres by specification, USD has ``metersPerUnit``, Collada
``<unit>``, FBX ``UnitScaleFactor``); BVH does not, so its reader guesses (see
:func:`mobjaverse.readers.bvh.detect_units`, which records its evidence in the clip's metadata). A rule
names the unit for the files whose path matches a shell pattern (``fnmatch``: ``*`` also crosses ``/``),
e.g. ``mocap/cmu/*.bvh=cmu`` or ``*.bvh=cm``; the clip then records ``units_auto = False``.
"""

from __future__ import annotations

from fnmatch import fnmatchcase
from pathlib import Path

#: formats whose reader takes a ``units`` option
UNIT_FORMATS = (".bvh",)


def parse_unit_overrides(specs) -> tuple[tuple[str, str], ...]:
    """``["PATTERN=UNIT", ...]`` to ``((pattern, unit), ...)``, checking each unit.

    Raises:
        ValueError: a rule without ``=``, or a unit the readers do not know.
    """
    from .readers.bvh import UNIT_SCALES

    rules = []
    for spec in specs or ():
        pattern, sep, unit = str(spec).rpartition("=")
        if not sep or not pattern or not unit:
            raise ValueError(f"units override {spec!r}: expected PATTERN=UNIT, e.g. '*.bvh=cm'")
        if unit not in UNIT_SCALES:
            raise ValueError(f"units override {spec!r}: unknown unit {unit!r}; known: {sorted(UNIT_SCALES)}")
        rules.append((pattern, unit))
    return tuple(rules)


def unit_override(path: str | Path, rules: tuple[tuple[str, str], ...]) -> str | None:
    """The unit the first matching rule gives ``path`` (as given, or its file name), or None."""
    p = Path(path)
    if p.suffix.lower() not in UNIT_FORMATS:
        return None
    text = p.as_posix()
    for pattern, unit in rules:
        if fnmatchcase(text, pattern) or fnmatchcase(p.name, pattern):
            return unit
    return None

"""Completion markers: a task is done when its marker exists and everything the marker vouches for is intact.

A marker is a small JSON file written (atomically, durably) only after every output file of its task has
been committed. It records what the task was (so a marker of another plan is not trusted) and, for each
output file, its path relative to the run's root, size and SHA-256. On resume a marker is believed only
when every file it lists exists with that size (and, with ``verify="checksum"``, that digest); otherwise
the task is redone from a clean slate. Torn or foreign markers are treated the same way.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Any

from .atomic import is_tmp_of, read_json, write_json_atomic

log = logging.getLogger(__name__)

#: ``size`` checks presence and length only; ``checksum`` also re-reads every file (SHA-256).
VERIFY_MODES = ("size", "checksum")


def file_digest(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def describe_outputs(root: Path, files: list[Path]) -> list[dict[str, Any]]:
    """``[{path, size, sha256}]`` of committed output files, paths relative to ``root``."""
    return [{"path": f.relative_to(root).as_posix(), "size": f.stat().st_size, "sha256": file_digest(f)}
            for f in files]  # fmt: skip


def write_marker(path: Path, task: dict[str, Any], root: Path, files: list[Path],
                 info: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """Write the marker of a task whose ``files`` are committed; returns its content."""
    content = {**(info or {}), "task_id": task, "files": [f.name for f in files],
               "outputs": describe_outputs(root, files)}  # fmt: skip
    write_json_atomic(path, content)
    return content


def check_marker(path: Path, task: dict[str, Any], root: Path, verify: str = "size") -> dict[str, Any] | None:
    """The marker's content when it vouches for ``task`` and its outputs are intact, else None."""
    if verify not in VERIFY_MODES:
        raise ValueError(f"verify must be one of {VERIFY_MODES}, got {verify!r}")
    if not path.is_file():
        return None
    try:
        content = read_json(path)
    except (OSError, ValueError):
        log.warning("%s: unreadable marker, redoing its task", path)
        return None
    if not isinstance(content, dict) or content.get("task_id") != task:
        log.warning("%s: marker of another task, redoing it", path)
        return None
    for out in content.get("outputs", []):
        f = root / out["path"]
        try:
            ok = f.stat().st_size == out["size"] and (verify == "size" or file_digest(f) == out["sha256"])
        except (OSError, KeyError, TypeError):
            ok = False
        if not ok:
            log.warning("%s: output %s is missing or damaged, redoing its task", path, out.get("path"))
            return None
    return content


def clean_task_outputs(folders: list[Path], prefix: str, marker: Path | None = None) -> None:
    """Remove what an unfinished attempt of a task left: its shards ``<prefix>-*`` and temporary files.

    Also removes a marker that is not trusted and any torn temporary copy of it.
    """
    for d in folders:
        if not d.is_dir():
            continue
        for p in d.iterdir():
            if p.name.startswith(prefix + "-") or is_tmp_of(p, prefix + "-"):
                p.unlink(missing_ok=True)
    if marker is not None:
        marker.unlink(missing_ok=True)
        if marker.parent.is_dir():
            for p in marker.parent.iterdir():
                if is_tmp_of(p, marker.name):
                    p.unlink(missing_ok=True)

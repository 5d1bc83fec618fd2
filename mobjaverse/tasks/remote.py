"""Outputs on object storage: tasks run into a local staging folder, and the driver publishes each task.

Object stores have no rename, but a single upload (PUT) appears whole or not at all. So a task commits
locally as everywhere else; then the driver uploads its output files and, last, its marker, and removes
the local copies. On start, the remote bookkeeping folder (plan and markers) is mirrored down, so the
local view of "what is done" is exactly the remote one: a task killed between its upload and its
marker's upload is redone (its files are rewritten under the same names). A marker is trusted when every
file it lists exists remotely with the recorded size.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from .. import storage
from .atomic import read_json

log = logging.getLogger(__name__)


class RemoteMirror:
    """A remote output folder (``url``) and its local staging folder."""

    def __init__(self, url: str, staging: Path | None = None):
        self.url = url.rstrip("/")
        self.remote = storage.Remote.of(self.url)
        self.staging = staging or storage.private_cache_dir("staging", self.url)

    def _rpath(self, rel: str) -> str:
        return f"{self.remote.path.rstrip('/')}/{rel}"

    def pull(self, folder: str) -> None:
        """Make ``staging/folder`` a copy of the remote ``folder`` (files there and nowhere else)."""
        local = self.staging / folder
        local.mkdir(parents=True, exist_ok=True)
        fs, base = self.remote.fs, self._rpath(folder)
        fs.invalidate_cache()
        remote_names = set()
        if fs.isdir(base):
            for p in fs.ls(base, detail=False):
                name = p.rstrip("/").rsplit("/", 1)[-1]
                if name.startswith(".") or fs.isdir(p):
                    continue
                remote_names.add(name)
                fs.get_file(p, str(local / name))
        for f in local.iterdir():
            if f.is_file() and f.name not in remote_names:
                f.unlink()

    def push_file(self, local: Path) -> None:
        rel = local.relative_to(self.staging).as_posix()
        self.remote.fs.put_file(str(local), self._rpath(rel))

    def push_task(self, marker: Path, content: dict[str, Any]) -> None:
        """Upload a committed task: its outputs, then its marker; the local outputs are removed."""
        for out in content.get("outputs", []):
            f = self.staging / out["path"]
            if f.is_file():
                self.push_file(f)
        self.push_file(marker)
        for out in content.get("outputs", []):
            (self.staging / out["path"]).unlink(missing_ok=True)

    def check(self, marker: Path, task_id: dict[str, Any]) -> dict[str, Any] | None:
        """The marker (pulled from the remote) when every output it lists is on the remote with its size."""
        if not marker.is_file():
            return None
        try:
            content = read_json(marker)
        except (OSError, ValueError):
            return None
        if not isinstance(content, dict) or content.get("task_id") != task_id:
            return None
        for out in content.get("outputs", []):
            try:
                size = self.remote.fs.info(self._rpath(out["path"])).get("size")
            except (OSError, KeyError):
                size = None
            if size != out["size"]:
                log.warning("%s: %s is missing or damaged on %s, redoing its task", marker.name, out["path"], self.url)
                return None
        return content

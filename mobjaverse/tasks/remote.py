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


def pull_tree(url: str, local: Path, include=None, exact: bool = False) -> None:
    """Copy every object under ``url`` into ``local`` where the local file is missing or of another size.

    ``include(relpath) -> bool`` limits what is copied (e.g. only the tables a stage reads). With ``exact``,
    local files the remote does not hold (under ``include``) are removed, so ``local`` is a copy of the remote.
    """
    r = storage.Remote.of(url)
    r.fs.invalidate_cache()
    base = r.path.rstrip("/")
    if not r.fs.isdir(base):
        raise FileNotFoundError(f"{url}: no such prefix")
    held = set()
    for p, info in r.fs.find(base, detail=True).items():
        rel = p[len(base) :].lstrip("/")
        if not rel or (include is not None and not include(rel)):
            continue
        held.add(rel)
        target = local / rel
        if target.is_file() and target.stat().st_size == info.get("size"):
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.pull.tmp")
        r.fs.get_file(p, str(tmp))
        tmp.replace(target)
    if exact and local.is_dir():
        for f in local.rglob("*"):
            rel = f.relative_to(local).as_posix()
            if f.is_file() and rel not in held and (include is None or include(rel)):
                f.unlink()


def push_tree(local: Path, url: str) -> None:
    """Make the objects under ``url`` match ``local``: upload new or resized files, delete objects gone locally.

    Bookkeeping JSON is uploaded after the tables in the same folder, so a remote marker never names a
    table that is not there yet.
    """
    r = storage.Remote.of(url)
    r.fs.invalidate_cache()
    base = r.path.rstrip("/")
    remote = {
        p[len(base) :].lstrip("/"): info.get("size")
        for p, info in (r.fs.find(base, detail=True).items() if r.fs.isdir(base) else [])
    }
    files = [
        f for f in local.rglob("*") if f.is_file() and not any(s.startswith(".") for s in f.relative_to(local).parts)
    ]
    files.sort(key=lambda f: (f.suffix == ".json", str(f)))
    for f in files:
        rel = f.relative_to(local).as_posix()
        if remote.get(rel) != f.stat().st_size or f.suffix == ".json":
            r.fs.put_file(str(f), f"{base}/{rel}")
    keep = {f.relative_to(local).as_posix() for f in files}
    for rel in sorted(set(remote) - keep):
        if rel:
            r.fs.rm_file(f"{base}/{rel}")

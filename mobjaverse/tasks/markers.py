"""Completion markers: a task is done when its marker exists and everything the marker vouches for is intact.

Every stage, ingest and each curation stage alike, keeps its markers at ``<stage folder>/_done/<task>.json``
(:func:`mobjaverse_schemas.layout.marker_path`): one dialect for every output of the task framework.

A marker is a small JSON file written (atomically, durably) only after every output file of its task has
been committed. It records what the task was (so a marker of another plan is not trusted) and, for each
output file, its path relative to the run's root, size and checksum (``"digest": "<algorithm>:<hex>"``). On
resume a marker is believed only when every file it lists exists with that size (and, with
``verify="checksum"``, that digest); otherwise the task is redone from a clean slate. Torn or foreign markers
are treated the same way.

The checksum is XXH3-128 (the ``xxhash`` package): about 15 times faster than SHA-256 on this kind of machine
(5.9 GB/s against 0.4 GB/s measured under load), which matters because every task hashes everything it wrote
(at J = 64, T = 256 SHA-256 cost about 1 ms a clip per stage). A marker guards against torn, truncated and
damaged files, not against someone who can write the folder (who could rewrite the markers too), so a
non-cryptographic hash does the job. Markers written with SHA-256 (older runs, or without ``xxhash``) are
still verified with it. Source files keep their SHA-256 (:func:`file_digest`): that is their identity.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Any

from mobjaverse_schemas import layout

from .atomic import boot_id, is_tmp_of, read_json, write_json_atomic

log = logging.getLogger(__name__)

#: ``size`` checks presence and length only; ``checksum`` also re-reads every file (SHA-256).
VERIFY_MODES = ("size", "checksum")


def _hashed(h, path: Path, chunk: int):
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                return h
            h.update(b)


def file_digest(path: Path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes, hex (a source file's identity)."""
    return _hashed(hashlib.sha256(), path, chunk).hexdigest()


def _xxh3():
    try:
        import xxhash
    except ImportError:
        return None
    return xxhash.xxh3_128


#: the algorithm new markers use
MARKER_ALGORITHM = "xxh3_128" if _xxh3() is not None else "sha256"


def digest_file(path: Path, algorithm: str = MARKER_ALGORITHM, chunk: int = 4 << 20) -> str:
    """``"<algorithm>:<hex>"`` of a file's bytes (``xxh3_128`` or ``sha256``)."""
    if algorithm == "sha256":
        return f"sha256:{file_digest(path)}"
    make = _xxh3() if algorithm == "xxh3_128" else None
    if make is None:
        raise ValueError(f"checksum algorithm {algorithm!r} is not available (xxh3_128 needs: pip install xxhash)")
    return f"{algorithm}:{_hashed(make(), path, chunk).hexdigest()}"


def output_digest(entry: dict[str, Any]) -> str | None:
    """The ``"<algorithm>:<hex>"`` a marker's output entry records (older markers: a bare ``sha256``)."""
    d = entry.get("digest")
    if isinstance(d, str) and ":" in d:
        return d
    if isinstance(entry.get("sha256"), str):
        return f"sha256:{entry['sha256']}"
    return None


def digest_matches(path: Path, recorded: str) -> bool:
    """Whether ``path``'s bytes have the recorded digest (False when its algorithm is not available here)."""
    algorithm = recorded.split(":", 1)[0]
    try:
        return digest_file(path, algorithm) == recorded
    except ValueError:
        log.warning("%s: its marker's checksum is %s, which this environment cannot compute", path, algorithm)
        return False


def describe_outputs(root: Path, files: list[Path]) -> list[dict[str, Any]]:
    """``[{path, size, digest}]`` of committed output files, paths relative to ``root``."""
    return [
        {"path": f.relative_to(root).as_posix(), "size": f.stat().st_size, "digest": digest_file(f)} for f in files
    ]


#: the folder of :func:`record_files` manifests, beside the files they vouch for
MANIFEST_DIR = layout.MANIFEST_DIR


def record_files(folder: Path, files: list[Path], name: str) -> Path:
    """Vouch for ``files`` of ``folder`` committed outside any task (a published table, a side table): write
    ``folder/_manifest/<name>.json`` with their size and checksum, paths relative to ``folder``, so that
    ``mobjaverse verify`` checks them as it checks a task's outputs. Returns the manifest's path."""
    path = layout.manifest_path(folder, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {"outputs": describe_outputs(Path(folder), list(files))})
    return path


def write_marker(
    path: Path, task: dict[str, Any], root: Path, files: list[Path], info: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write the marker of a task whose ``files`` are committed; returns its content."""
    content = {
        **(info or {}),
        "task_id": task,
        "files": [f.name for f in files],
        "outputs": describe_outputs(root, files),
    }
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
            recorded = output_digest(out)
            ok = (
                f.stat().st_size == out["size"]
                and recorded is not None
                and (verify == "size" or digest_matches(f, recorded))
            )
        except (OSError, KeyError, TypeError):
            ok = False
        if not ok:
            log.warning("%s: output %s is missing or damaged, redoing its task", path, out.get("path"))
            return None
    return content


def unsynced_damage(done: Path, root: Path) -> list[Path]:
    """The markers under ``done`` whose outputs were written without ``fsync`` in another boot of the machine (or
    where no boot id is known) and are no longer intact: what a machine crash took. Durable outputs, and
    unsynced ones of the running boot (a killed process leaves its writes in the page cache), are trusted as
    they are, so this reads files only after a reboot."""
    here = boot_id()
    bad = []
    for m in sorted(done.glob("*.json")) if done.is_dir() else []:
        try:
            content = read_json(m)
        except (OSError, ValueError):
            bad.append(m)
            continue
        u = content.get("unsynced") if isinstance(content, dict) else None
        if not u or (here is not None and u.get("boot") == here):
            continue
        if check_marker(m, content.get("task_id"), root, "checksum") is None:
            bad.append(m)
    return bad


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

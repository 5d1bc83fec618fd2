"""Durable, atomic file writes: a file appears whole under its final name, or not at all.

Every temporary name is unique per attempt (process id and a random part), so two runs that overlap (a
restarted driver while the old one's workers still finish) never write to, or rename, each other's files.
A commit is: write the temporary file, ``fsync`` it, rename it onto the final name, ``fsync`` the folder.
Only after that may a completion marker vouch for the file.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any

#: Every temporary file starts with "." and ends with this, so readers skip them and cleaners find them.
TMP_SUFFIX = ".tmp"


def tmp_name(final: Path) -> Path:
    """A temporary sibling of ``final``, unique to this attempt: ``.<name>.<pid>-<random>.tmp``."""
    return final.with_name(f".{final.name}.{os.getpid()}-{uuid.uuid4().hex[:12]}{TMP_SUFFIX}")


def is_tmp_of(path: Path, final_name_prefix: str) -> bool:
    """True for a temporary file left by an attempt at a file whose name starts with ``final_name_prefix``."""
    n = path.name
    return n.startswith("." + final_name_prefix) and TMP_SUFFIX in n


def fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit(tmp: Path, final: Path, durable: bool = True) -> None:
    """``fsync`` ``tmp``, rename it onto ``final`` and ``fsync`` the folder; ``durable=False`` only renames (the
    file is whole under its name for every process, but a machine crash may lose it: see :func:`boot_id`)."""
    if durable:
        fsync_file(tmp)
    os.replace(tmp, final)
    if durable:
        fsync_dir(final.parent)


def boot_id() -> str | None:
    """An id of the running kernel (Linux: ``/proc/sys/kernel/random/boot_id``), None where there is none.

    A file written without ``fsync`` is safe from anything but a crash of the machine: a killed process leaves
    what it wrote in the kernel's page cache. A marker of such a file records the boot it was written in; the
    same boot id later means the data is there, another (or None) means it must be checked.
    """
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip() or None
    except OSError:
        return None


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` durably and atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        commit(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` so that it appears whole or not at all, and survives a power cut."""
    write_bytes_atomic(path, json.dumps(obj, indent=1, sort_keys=True, default=str).encode())


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


def remove_stale_tmp(folder: Path) -> int:
    """Remove every temporary file directly in ``folder`` (left by killed attempts); returns how many."""
    n = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.startswith(".") and TMP_SUFFIX in p.name and p.is_file():
                p.unlink(missing_ok=True)
                n += 1
    return n

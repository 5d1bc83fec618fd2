"""What an ingest run is made of: its input files (local or remote, given or from a manifest), the names its
rows record, and its deterministic task plan. :mod:`mobjaverse.ingest` runs it."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from . import storage
from .readers import READERS, engine_for
from .readers.base import IngestError


def collect_files(paths: Iterable[str | os.PathLike], engine: str = "auto") -> list[Path | str]:
    """Every ingestible file under ``paths`` (files taken as given, folders searched recursively), sorted, unique.

    Paths may be URLs (``s3://bucket/prefix``, ``file://``, ... see :mod:`mobjaverse.storage`): remote files
    come back as URL strings, local ones as Paths. Hidden files and folders are skipped. With
    ``engine="blender"``, glTF and BVH files are routed to Blender.
    """
    found: set[Path | str] = set()
    for given in paths:
        loc = storage.normalise(given)
        if isinstance(loc, str):
            found |= _collect_remote(loc)
            continue
        p = loc
        if p.is_dir():
            for f in _walk(p):
                rel = f.relative_to(p).parts
                # anything named like an ingestible file is taken, whatever it is: a folder, a FIFO, a device
                # or a dangling or looping link gets its failure row from the reader's check, never silence
                if f.suffix.lower() in READERS and not any(s.startswith(".") for s in rel):
                    found.add(f)
        elif p.exists():
            found.add(p)
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
    return sorted(found, key=lambda f: (engine_rank(f, engine), str(f)))


def _walk(root: Path):
    """Every entry under ``root`` (files, folders, links, FIFOs, ...), without following links to folders, so a
    link loop or a link to a large tree outside the input is never walked."""
    for folder, dirs, files in os.walk(root, followlinks=False):
        base = Path(folder)
        for name in dirs:
            yield base / name
        for name in files:
            yield base / name


def lossless_name(name: str) -> str:
    """``name`` (a path or URL) as text every table can hold, from which :func:`name_bytes` gives back its exact bytes.

    The escaping: a backslash is written ``\\\\``, and each byte of the name that is not part of valid UTF-8 (which
    Python keeps as a surrogate escape, ``os.fsdecode``) is written ``\\xNN``; everything else is kept as it is.
    """
    try:
        raw = name.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:  # a lone surrogate no file system gives: kept visible, not recoverable
        return printable(name.replace("\\", "\\\\"))
    return raw.replace(b"\\", b"\\\\").decode("utf-8", "backslashreplace")


def name_bytes(text: str) -> bytes:
    """The exact bytes of the name that :func:`lossless_name` wrote as ``text`` (``os.fsdecode`` of them is the path
    to open)."""
    out = bytearray()
    i = 0
    while i < len(text):
        j = text.find("\\", i)
        if j < 0:
            out += text[i:].encode("utf-8", "surrogateescape")
            break
        out += text[i:j].encode("utf-8", "surrogateescape")
        if text.startswith("\\\\", j):
            out += b"\\"
            i = j + 2
        elif text[j + 1 : j + 2] == "x" and len(text) >= j + 4:
            out.append(int(text[j + 2 : j + 4], 16))
            i = j + 4
        else:
            raise ValueError(f"{text!r}: not a name written by lossless_name (a lone backslash at {j})")
    return bytes(out)


def printable(text: str) -> str:
    """``text`` (a message, a joint or clip name read from a file) with whatever UTF-8 cannot hold written as
    backslash escapes, so a row never fails to encode; text that UTF-8 holds is kept unchanged."""
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        return text.encode("utf-8", "surrogateescape" if _only_byte_escapes(text) else "backslashreplace").decode(
            "utf-8", "backslashreplace"
        )


def _only_byte_escapes(text: str) -> bool:
    return all(not 0xD800 <= ord(c) <= 0xDFFF or 0xDC80 <= ord(c) <= 0xDCFF for c in text)


def input_roots(paths: Iterable[str | os.PathLike]) -> tuple[str, ...]:
    """The local folders symbolic links may lead into: each folder given, and the folder of each file given."""
    roots = []
    for given in paths:
        loc = storage.normalise(given)
        if isinstance(loc, Path):
            roots.append(str((loc if loc.is_dir() else loc.parent).resolve()))
    return tuple(roots)


def find_duplicates(files: list[Path | str], names: dict[str, str], roots: tuple[str, ...] = ()) -> dict[str, str]:
    """Local files whose bytes equal an earlier file's (in ``files`` order): ``file -> that file's name``.

    Only files of one size are hashed; anything but a regular file inside ``roots`` is left to the reader's
    checks (never opened here).
    """
    import stat

    by_size: dict[int, list[Path]] = {}
    real_roots = [Path(r).resolve() for r in roots]
    for f in files:
        if not isinstance(f, Path):
            continue
        try:
            st = os.stat(f)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode) or st.st_size == 0:
            continue
        if real_roots and not any(r == f.resolve() or r in f.resolve().parents for r in real_roots):
            continue
        by_size.setdefault(st.st_size, []).append(f)
    out: dict[str, str] = {}
    for group in by_size.values():
        if len(group) < 2:
            continue
        first: dict[str, Path] = {}
        for f in group:
            h = hashlib.sha256()
            with open(f, "rb") as fh:
                while block := fh.read(1 << 20):
                    h.update(block)
            d = h.hexdigest()
            if d in first:
                out[str(f)] = names.get(str(first[d]), str(first[d]))
            else:
                first[d] = f
    return out


def _collect_remote(url: str) -> set[str]:
    r = storage.Remote.of(url)
    if r.fs.isdir(r.path):
        base = r.path.rstrip("/")
        out = set()
        for f in r.fs.find(base):
            rel = f[len(base) :].lstrip("/").split("/")
            if PurePosixPath(f).suffix.lower() in READERS and not any(s.startswith(".") for s in rel):
                out.add(r.url_of(f))
        return out
    if r.fs.exists(r.path):
        return {url}
    raise FileNotFoundError(f"{url}: no such file or prefix")


def engine_rank(path: Path, engine: str = "auto") -> int:
    try:
        return 1 if engine_for(path, engine) == "blender" else 0
    except IngestError:
        return 0  # fails fast in a native task, with its reason


@dataclass
class Task:
    """Files read together and committed with one marker.

    ``names`` are what the rows record as ``source_path`` (relative to the input root, or the URL), and
    ``info`` what a manifest says about each file (licence, source URL, source metadata), or None.
    """

    index: int
    files: list[Path | str]
    blender: bool
    names: list[str] | None = None
    info: list[dict | None] | None = None
    #: file -> the ``source_path`` of an earlier file with the same bytes (ingested once, under that name)
    duplicates: dict[str, str] | None = None


def make_tasks(
    files: list[Path | str],
    task_size: int,
    engine: str = "auto",
    names: dict[str, str] | None = None,
    info: dict[str, dict] | None = None,
    duplicates: dict[str, str] | None = None,
) -> list[Task]:
    """Deterministic tasks; a task never mixes Blender and native files."""
    tasks: list[Task] = []
    for blender in (False, True):
        group = [f for f in files if (engine_rank(f, engine) == 1) == blender]
        for k in range(0, len(group), task_size):
            chunk = group[k : k + task_size]
            dup = {str(f): duplicates[str(f)] for f in chunk if str(f) in (duplicates or {})}
            tasks.append(
                Task(
                    len(tasks),
                    chunk,
                    blender,
                    [names.get(str(f), str(f)) for f in chunk] if names else None,
                    [info.get(str(f)) for f in chunk] if info else None,
                    dup or None,
                )
            )
    return tasks


def source_names(paths: Iterable[str | os.PathLike], files: list[Path | str]) -> dict[str, str]:
    """What each file's rows record as ``source_path``: its path relative to the input folder it was found in
    (the file name for a file given by itself), or its URL; never an absolute path of one machine."""
    roots = []
    for given in paths:
        loc = storage.normalise(given)
        if isinstance(loc, Path):
            roots.append(loc)
    names = {}
    for f in files:
        if isinstance(f, str):
            names[f] = lossless_name(f)
            continue
        name = f.name
        for r in roots:
            if r.is_dir() and (r == f.parent or r in f.parents):
                name = f.relative_to(r).as_posix()
                break
        names[str(f)] = lossless_name(name)
    return names


def manifest_inputs(manifest: str | os.PathLike) -> tuple[list[Path | str], dict[str, str], dict[str, dict]]:
    """The files of a manifest (rows whose fetch did not fail), their ``source_path`` and their source info."""
    from .sources.manifest import read_manifest, resolve

    files, names, info = [], {}, {}
    for row in read_manifest(manifest):
        if row.get("fetch_status") not in (None, "ok"):
            continue
        f = resolve(manifest, row["path"])
        if isinstance(f, Path) and not f.is_file():
            raise FileNotFoundError(f"{manifest}: {row['path']} ({f}) is missing; run `mobjaverse fetch` first")
        files.append(f)
        names[str(f)] = lossless_name(row["path"])
        info[str(f)] = {k: row.get(k) for k in ("licence", "source_url", "source", "sha256", "metadata_json")}
    return files, names, info


def gather_inputs(paths, manifest, engine: str) -> tuple[list, dict[str, str], dict[str, dict]]:
    paths = list(paths)
    files = collect_files(paths, engine) if paths else []
    names = source_names(paths, files)
    info: dict[str, dict] = {}
    if manifest is not None:
        m_files, m_names, info = manifest_inputs(manifest)
        seen = {str(f) for f in files}
        files += [f for f in m_files if str(f) not in seen]
        names.update(m_names)
        files.sort(key=lambda f: (engine_rank(f, engine), str(f)))
    if not files:
        raise ValueError(
            "nothing to ingest: no readable files under the given paths"
            + (f" or in {manifest}" if manifest is not None else "")
        )
    return files, names, info


def plan_record(files: list, task_size: int, options, info: dict | None, names: dict | None) -> dict:
    current = {"files": [str(f) for f in files], "task_size": task_size, "fps": options.fps, "engine": options.engine}
    if info:  # what a manifest says about the files is part of the output (licences, sources)
        current["manifest_sha256"] = hashlib.sha256(json.dumps(info, sort_keys=True).encode()).hexdigest()
    if names:  # and so is what the rows record as source_path
        current["names_sha256"] = hashlib.sha256(json.dumps(names, sort_keys=True).encode()).hexdigest()
    return current

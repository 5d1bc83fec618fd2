"""``mobjaverse verify DATASET``: is every shard of a dataset folder what was committed?

Every task's completion marker records, at commit time, each output file's path, size and checksum
(:mod:`mobjaverse.tasks.markers`): those records are the dataset's manifest. Verification checks every
Parquet file under the folder against it (present, same size, same digest) and reads every page of every
shard with its CRC checked (``write_page_checksum`` at write time), so damage is found both where the manifest
vouches for a file and where it does not (a file copied in by hand, or moved after its task). A damaged
shard is never silently read: :class:`mobjaverse.shards.ShardReader` verifies page checksums too.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mobjaverse_schemas import layout

from .shards import ShardError, open_shard
from .tasks.markers import digest_file, output_digest

#: the markers of an ingest folder written before every stage kept its markers in ``_done/`` (read, never
#: written: such a folder can still be verified, though ingest no longer resumes it)
LEGACY_MARKER_GLOBS = (f"**/{layout.LEGACY_INGEST_TASKS_DIR}/*.done", f"**/{layout.LEGACY_INGEST_TASKS_DIR}/*.json")
#: marker files of the task framework (every stage folder's ``_done/<task>.json``; paths relative to the dataset
#: folder), then those of the earlier ingest bookkeeping
MARKER_GLOBS = (layout.MARKER_GLOB, *LEGACY_MARKER_GLOBS)
#: manifests of files committed outside a task (:func:`mobjaverse.tasks.markers.record_files`: a curated folder's
#: published ``assets/`` and ``failures/``, the ``vlm_verdicts/`` shards, ``review/decisions.parquet``); their
#: paths are relative to the folder holding the ``_manifest`` folder
MANIFEST_GLOB = layout.MANIFEST_GLOB


@dataclass
class VerifyReport:
    """What :func:`verify_dataset` found; ``ok`` when nothing is damaged or missing."""

    checked: int = 0
    vouched: int = 0
    damaged: list[tuple[str, str]] = field(default_factory=list)  # (path, why)
    missing: list[str] = field(default_factory=list)  # listed by a marker, absent (and not moved)
    unvouched: list[str] = field(default_factory=list)  # readable, but no marker lists it

    @property
    def ok(self) -> bool:
        return not self.damaged and not self.missing

    def to_dict(self) -> dict:
        return {
            "ok": self.ok,
            "checked": self.checked,
            "vouched": self.vouched,
            "damaged": self.damaged,
            "missing": self.missing,
            "unvouched": self.unvouched,
        }


def manifest(root: Path) -> dict[str, dict]:
    """``relative path -> {size, digest}`` from every completion marker under ``root``."""
    out: dict[str, dict] = {}
    markers = [(m, "") for pattern in MARKER_GLOBS for m in sorted(root.glob(pattern))]
    markers += [(m, m.parent.parent.relative_to(root).as_posix()) for m in sorted(root.glob(MANIFEST_GLOB))]
    # a hidden folder is an unfinished write (a table being built to replace another): its markers vouch for
    # files that are not in place yet
    markers = [(m, base) for m, base in markers if not _hidden(m, root)]
    for m, base in markers:
        try:
            content = json.loads(m.read_text())
        except (OSError, ValueError):
            continue
        for o in content.get("outputs", []) if isinstance(content, dict) else []:
            digest = output_digest(o) if isinstance(o, dict) else None
            if digest is not None and {"path", "size"} <= set(o) and isinstance(o["path"], str):
                rel = o["path"] if base in ("", ".") else f"{base}/{o['path']}"
                out[rel] = {"size": o["size"], "digest": digest, "marker": str(m.relative_to(root))}
    return out


def _hidden(path: Path, root: Path) -> bool:
    return any(part.startswith(".") for part in path.relative_to(root).parts)


def read_every_page(path: Path) -> None:
    """Decode every row group of a shard with page checksums verified (raises :class:`ShardError`)."""
    pf = open_shard(path)
    for g in range(pf.metadata.num_row_groups):
        try:
            pf.read_row_group(g, use_threads=False)
        except Exception as e:  # pyarrow raises several types for damage; all of them mean "damaged"
            raise ShardError(f"{path}: row group {g}: {e}") from e


def verify_dataset(root: str | os.PathLike) -> VerifyReport:
    """Check every Parquet file under ``root`` against the markers' manifest and its own page checksums."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset folder")
    expected = manifest(root)
    by_digest = {v["digest"]: k for k, v in expected.items()}
    algorithms = sorted({d.split(":", 1)[0] for d in by_digest})
    report = VerifyReport()
    seen_digests = set()
    for f in sorted(root.rglob("*.parquet")):
        if _hidden(f, root):
            continue  # a temporary file (or folder) of an unfinished write
        rel = f.relative_to(root).as_posix()
        report.checked += 1
        try:
            read_every_page(f)
        except ShardError as e:
            report.damaged.append((rel, str(e).removeprefix(f"{f}: ")))
            continue
        entry = expected.get(rel)
        digests = set()
        for a in algorithms if entry is not None or by_digest else ():
            try:
                digests.add(digest_file(f, a))
            except ValueError:  # an algorithm this environment lacks: those entries cannot vouch here
                pass
        if entry is not None:
            report.vouched += 1
            seen_digests |= digests
            if f.stat().st_size != entry["size"] or entry["digest"] not in digests:
                report.damaged.append((rel, f"differs from what {entry['marker']} recorded at commit time"))
        elif digests & by_digest.keys():
            report.vouched += 1  # committed elsewhere, then moved here (a stage's output published to clips/)
            seen_digests |= digests
        else:
            report.unvouched.append(rel)
    for rel, entry in expected.items():
        if entry["digest"] not in seen_digests and not (root / rel).exists():
            # intermediate outputs a finished run removed on purpose are not "missing": their marker's
            # folder is gone with them
            if (root / rel).parent.exists() and rel.endswith(".parquet"):
                report.missing.append(rel)
    return report

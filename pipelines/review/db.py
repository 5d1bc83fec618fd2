"""The review database: SQLite in WAL mode, one file beside the dataset (``<DATASET>/review/review.sqlite``).

Every state change is one ``BEGIN IMMEDIATE`` transaction committed with ``synchronous=FULL`` before the
caller answers the page, so a decision the page was told is saved survives the server being killed (and,
with FULL, a power cut). Tables:

* ``clips``: the queue (clip id, priority, category, reviews wanted: 1, or 2 for the double-review sample,
  reviews done, active: still selected from the dataset).
* ``leases``: at most one per clip and one per reviewer, with an expiry; an abandoned clip returns to the
  queue when its lease expires.
* ``decisions``: accept / reject (reason, note) / skip, by reviewer; undo marks a row ``undone`` instead of
  deleting it. ``action_id`` (a random id the page makes per action) makes a retried request idempotent.
* ``audit``: one row per action (sign-in, lease, decide, skip, undo, sign-out), append-only.
* ``sessions``: signed-in browsers (the SHA-256 of the cookie, never the cookie) and their CSRF tokens,
  so that a restarted server keeps its reviewers signed in.
"""

from __future__ import annotations

import hashlib
import json
import secrets
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS clips (
    num INTEGER PRIMARY KEY,            -- the clip's number in URLs: no clip id string reaches a route
    clip_id TEXT NOT NULL UNIQUE,
    category TEXT,
    priority REAL NOT NULL DEFAULT 0,
    position INTEGER NOT NULL,          -- dataset order, the tie-break
    required INTEGER NOT NULL DEFAULT 1,
    reviews INTEGER NOT NULL DEFAULT 0, -- accept/reject decisions not undone
    active INTEGER NOT NULL DEFAULT 1
);
CREATE INDEX IF NOT EXISTS clips_queue ON clips (active, priority DESC, position);
CREATE TABLE IF NOT EXISTS leases (
    clip_num INTEGER PRIMARY KEY REFERENCES clips (num),
    reviewer TEXT NOT NULL UNIQUE,
    expires REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS decisions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    clip_num INTEGER NOT NULL REFERENCES clips (num),
    reviewer TEXT NOT NULL,
    verdict TEXT NOT NULL CHECK (verdict IN ('accept', 'reject', 'skip')),
    reason TEXT,
    note TEXT,
    created REAL NOT NULL,
    undone REAL,
    action_id TEXT UNIQUE
);
CREATE INDEX IF NOT EXISTS decisions_clip ON decisions (clip_num, reviewer);
CREATE INDEX IF NOT EXISTS decisions_reviewer ON decisions (reviewer, id);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    ts REAL NOT NULL,
    reviewer TEXT,
    action TEXT NOT NULL,
    clip_id TEXT,
    detail TEXT
);
CREATE TABLE IF NOT EXISTS sessions (
    token_sha256 TEXT PRIMARY KEY,
    reviewer TEXT NOT NULL,
    csrf TEXT NOT NULL,
    created REAL NOT NULL
);
"""


class LeaseLost(Exception):
    """The reviewer no longer holds the clip (its lease expired and another reviewer took it)."""


class NothingToUndo(Exception):
    """The reviewer has no decision left to undo."""


@dataclass(frozen=True)
class Lease:
    num: int
    clip_id: str
    expires: float


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class ReviewDB:
    """Thread-safe access to one review database (a connection per thread).

    Args:
        path: the SQLite file (created with its folder when missing).
        lease_seconds: how long a clip stays with a reviewer who does nothing.
        synchronous: ``FULL`` (a committed decision survives a power cut) or ``NORMAL`` (it survives the
            process being killed, not the machine losing power; benchmarks/bench_review.py measures both).
    """

    def __init__(self, path: str | Path, lease_seconds: float = 600.0, synchronous: str = "FULL"):
        if synchronous not in ("FULL", "NORMAL"):
            raise ValueError(f"synchronous must be FULL or NORMAL, not {synchronous!r}")
        self.synchronous = synchronous
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lease_seconds = float(lease_seconds)
        self._local = threading.local()
        self._conn().executescript(_SCHEMA)
        with self.write() as c:
            c.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        version = self.meta("schema_version")
        if version != str(SCHEMA_VERSION):
            raise ValueError(f"{self.path}: review database schema {version}, this version reads {SCHEMA_VERSION}")

    # -- connections and transactions ----------------------------------------------------------------
    def _conn(self) -> sqlite3.Connection:
        c = getattr(self._local, "conn", None)
        if c is None:
            c = sqlite3.connect(self.path, timeout=30.0, isolation_level=None, check_same_thread=False)
            c.row_factory = sqlite3.Row
            c.execute("PRAGMA journal_mode=WAL")
            c.execute(f"PRAGMA synchronous={self.synchronous}")  # FULL: on disk before the page hears of it
            c.execute("PRAGMA foreign_keys=ON")
            c.execute("PRAGMA busy_timeout=30000")
            self._local.conn = c
        return c

    @contextmanager
    def write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction, taken at once (``BEGIN IMMEDIATE``), committed on success."""
        c = self._conn()
        c.execute("BEGIN IMMEDIATE")
        try:
            yield c
        except BaseException:
            c.execute("ROLLBACK")
            raise
        c.execute("COMMIT")

    def read(self, sql: str, args: Iterable[Any] = ()) -> list[sqlite3.Row]:
        return self._conn().execute(sql, tuple(args)).fetchall()

    def close(self) -> None:
        c = getattr(self._local, "conn", None)
        if c is not None:
            c.close()
            self._local.conn = None

    @staticmethod
    def _audit(
        c: sqlite3.Connection, reviewer: str | None, action: str, clip_id: str | None = None, **detail: Any
    ) -> None:
        c.execute(
            "INSERT INTO audit (ts, reviewer, action, clip_id, detail) VALUES (?, ?, ?, ?, ?)",
            (time.time(), reviewer, action, clip_id, json.dumps(detail, sort_keys=True) if detail else None),
        )

    def audit(self, reviewer: str | None, action: str, clip_id: str | None = None, **detail: Any) -> None:
        with self.write() as c:
            self._audit(c, reviewer, action, clip_id, **detail)

    def meta(self, key: str) -> str | None:
        rows = self.read("SELECT value FROM meta WHERE key = ?", (key,))
        return rows[0]["value"] if rows else None

    def set_meta(self, key: str, value: str) -> None:
        with self.write() as c:
            c.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    # -- the queue --------------------------------------------------------------------------------------
    def sync_clips(self, entries: list[dict[str, Any]]) -> dict[str, int]:
        """Make the queue the given clips (dicts with clip_id, category, priority, required), in order.

        Clips seen before keep their number and their decisions; clips no longer selected become inactive
        (their decisions stay); ``required`` is only ever raised, never below the reviews already done.
        """
        now = time.time()
        with self.write() as c:
            known = {r["clip_id"]: r["num"] for r in c.execute("SELECT clip_id, num FROM clips")}
            c.execute("UPDATE clips SET active = 0")
            added = 0
            for pos, e in enumerate(entries):
                cid = e["clip_id"]
                args = (e.get("category"), float(e.get("priority", 0.0)), pos, int(e.get("required", 1)))
                if cid in known:
                    c.execute(
                        "UPDATE clips SET category = ?, priority = ?, position = ?, required = ?, active = 1 "
                        "WHERE num = ?",
                        (*args, known[cid]),
                    )
                else:
                    c.execute(
                        "INSERT INTO clips (clip_id, category, priority, position, required) VALUES (?, ?, ?, ?, ?)",
                        (cid, *args),
                    )
                    added += 1
            c.execute("DELETE FROM leases WHERE expires < ?", (now,))
            self._audit(c, None, "sync", None, selected=len(entries), added=added)
        return {"selected": len(entries), "added": added}

    def clip_num(self, clip_id: str) -> int | None:
        rows = self.read("SELECT num FROM clips WHERE clip_id = ?", (clip_id,))
        return rows[0]["num"] if rows else None

    def clip_id(self, num: int) -> str | None:
        rows = self.read("SELECT clip_id FROM clips WHERE num = ?", (int(num),))
        return rows[0]["clip_id"] if rows else None

    def next_clip(self, reviewer: str) -> Lease | None:
        """The reviewer's current clip, or lease the next one nobody else holds; None when the queue is done."""
        now = time.time()
        expires = now + self.lease_seconds
        with self.write() as c:
            row = c.execute(
                "SELECT l.clip_num, c.clip_id FROM leases l JOIN clips c ON c.num = l.clip_num "
                "WHERE l.reviewer = ? AND l.expires >= ? AND c.active = 1",
                (reviewer, now),
            ).fetchone()
            if row is None:
                c.execute("DELETE FROM leases WHERE reviewer = ? OR expires < ?", (reviewer, now))
                row = c.execute(
                    "SELECT c.num AS clip_num, c.clip_id FROM clips c WHERE c.active = 1 AND c.reviews < c.required "
                    "AND NOT EXISTS (SELECT 1 FROM leases l WHERE l.clip_num = c.num) "
                    "AND NOT EXISTS (SELECT 1 FROM decisions d WHERE d.clip_num = c.num AND d.reviewer = ? "
                    "AND d.undone IS NULL) ORDER BY c.priority DESC, c.position LIMIT 1",
                    (reviewer,),
                ).fetchone()
                if row is None:
                    return None
                c.execute(
                    "INSERT INTO leases (clip_num, reviewer, expires) VALUES (?, ?, ?)",
                    (row["clip_num"], reviewer, expires),
                )
                self._audit(c, reviewer, "lease", row["clip_id"], expires=round(expires, 3))
            else:
                c.execute("UPDATE leases SET expires = ? WHERE clip_num = ?", (expires, row["clip_num"]))
            return Lease(row["clip_num"], row["clip_id"], expires)

    def decide(
        self,
        reviewer: str,
        num: int,
        verdict: str,
        reason: str | None = None,
        note: str | None = None,
        action_id: str | None = None,
        require_lease: bool = False,
    ) -> dict[str, Any]:
        """Record accept / reject / skip of clip ``num`` by ``reviewer`` and release it.

        Returns the stored decision; a repeated ``action_id`` returns the first one without a second row.
        ``require_lease``: the reviewer must hold the clip's lease (what the web app asks, so a reviewer decides
        only the clip on their screen); without it an operator's script may record a decision on any clip
        nobody else holds.

        Raises:
            LeaseLost: another reviewer holds the clip now, this reviewer already decided it, or
                ``require_lease`` and the reviewer does not hold it.
        """
        if verdict not in ("accept", "reject", "skip"):
            raise ValueError(f"verdict must be accept, reject or skip, not {verdict!r}")
        now = time.time()
        with self.write() as c:
            if action_id:
                old = c.execute("SELECT * FROM decisions WHERE action_id = ?", (action_id,)).fetchone()
                if old is not None:
                    return dict(old)
            clip = c.execute("SELECT clip_id FROM clips WHERE num = ?", (num,)).fetchone()
            if clip is None:
                raise KeyError(num)
            lease = c.execute("SELECT reviewer, expires FROM leases WHERE clip_num = ?", (num,)).fetchone()
            if lease is not None and lease["reviewer"] != reviewer and lease["expires"] >= now:
                raise LeaseLost(f"clip {clip['clip_id']} is with another reviewer now")
            mine = c.execute(
                "SELECT 1 FROM decisions WHERE clip_num = ? AND reviewer = ? AND undone IS NULL", (num, reviewer)
            ).fetchone()
            if mine is not None:
                raise LeaseLost(f"clip {clip['clip_id']} was already decided by {reviewer}")
            if require_lease and (lease is None or lease["reviewer"] != reviewer):
                raise LeaseLost(f"clip {clip['clip_id']} is not the one you hold: take it with next")
            if lease is None or lease["reviewer"] != reviewer:
                full = c.execute("SELECT reviews >= required FROM clips WHERE num = ?", (num,)).fetchone()[0]
                if full and verdict != "skip":
                    raise LeaseLost(f"clip {clip['clip_id']} has all its reviews")
            cur = c.execute(
                "INSERT INTO decisions (clip_num, reviewer, verdict, reason, note, created, action_id) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (num, reviewer, verdict, reason, note, now, action_id),
            )
            if verdict != "skip":
                c.execute("UPDATE clips SET reviews = reviews + 1 WHERE num = ?", (num,))
            c.execute("DELETE FROM leases WHERE clip_num = ? AND reviewer = ?", (num, reviewer))
            self._audit(c, reviewer, verdict, clip["clip_id"], reason=reason, note=note, decision=cur.lastrowid)
            return dict(c.execute("SELECT * FROM decisions WHERE id = ?", (cur.lastrowid,)).fetchone())

    def undo(self, reviewer: str) -> dict[str, Any]:
        """Withdraw the reviewer's latest decision; the clip comes back to them when nobody else holds it.

        Raises:
            NothingToUndo: no decision of this reviewer is left.
        """
        now = time.time()
        with self.write() as c:
            row = c.execute(
                "SELECT d.*, c.clip_id FROM decisions d JOIN clips c ON c.num = d.clip_num "
                "WHERE d.reviewer = ? AND d.undone IS NULL ORDER BY d.id DESC LIMIT 1",
                (reviewer,),
            ).fetchone()
            if row is None:
                raise NothingToUndo(reviewer)
            c.execute("UPDATE decisions SET undone = ? WHERE id = ?", (now, row["id"]))
            if row["verdict"] != "skip":
                c.execute("UPDATE clips SET reviews = reviews - 1 WHERE num = ?", (row["clip_num"],))
            c.execute("DELETE FROM leases WHERE expires < ?", (now,))
            held = c.execute("SELECT reviewer FROM leases WHERE clip_num = ?", (row["clip_num"],)).fetchone()
            returned = held is None or held["reviewer"] == reviewer
            if returned:
                c.execute("DELETE FROM leases WHERE reviewer = ?", (reviewer,))
                c.execute(
                    "INSERT OR REPLACE INTO leases (clip_num, reviewer, expires) VALUES (?, ?, ?)",
                    (row["clip_num"], reviewer, now + self.lease_seconds),
                )
            self._audit(c, reviewer, "undo", row["clip_id"], decision=row["id"], verdict=row["verdict"])
            return {"undone": row["id"], "clip_id": row["clip_id"], "verdict": row["verdict"], "returned": returned}

    def release(self, reviewer: str) -> None:
        with self.write() as c:
            c.execute("DELETE FROM leases WHERE reviewer = ?", (reviewer,))

    # -- sessions -----------------------------------------------------------------------------------------
    def new_session(self, reviewer: str) -> tuple[str, str]:
        """Sign ``reviewer`` in: returns (cookie token, CSRF token)."""
        token, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
        with self.write() as c:
            c.execute("INSERT INTO sessions VALUES (?, ?, ?, ?)", (_sha(token), reviewer, csrf, time.time()))
            self._audit(c, reviewer, "sign_in")
        return token, csrf

    def session(self, token: str | None) -> tuple[str, str] | None:
        """(reviewer, CSRF token) of a cookie token, or None."""
        if not token or len(token) > 128:
            return None
        rows = self.read("SELECT reviewer, csrf FROM sessions WHERE token_sha256 = ?", (_sha(token),))
        return (rows[0]["reviewer"], rows[0]["csrf"]) if rows else None

    def end_session(self, token: str) -> None:
        with self.write() as c:
            row = c.execute("SELECT reviewer FROM sessions WHERE token_sha256 = ?", (_sha(token),)).fetchone()
            c.execute("DELETE FROM sessions WHERE token_sha256 = ?", (_sha(token),))
            if row is not None:
                c.execute("DELETE FROM leases WHERE reviewer = ?", (row["reviewer"],))
                self._audit(c, row["reviewer"], "sign_out")

    # -- reading the results -----------------------------------------------------------------------------
    def decisions(self, include_undone: bool = False) -> list[dict[str, Any]]:
        """Every accept/reject/skip row with its clip id, oldest first."""
        where = "" if include_undone else "WHERE d.undone IS NULL"
        rows = self.read(
            f"SELECT d.*, c.clip_id FROM decisions d JOIN clips c ON c.num = d.clip_num {where} ORDER BY d.id"
        )
        return [dict(r) for r in rows]

    def progress(self, reviewer: str | None = None) -> dict[str, Any]:
        """Counts overall (clips done, pending, accepted, rejected), per reviewer, and double-review agreement."""
        total, done = self.read("SELECT COUNT(*), COALESCE(SUM(reviews >= required), 0) FROM clips WHERE active = 1")[
            0
        ]
        per = {
            r["reviewer"]: {"accept": r["a"], "reject": r["r"], "skip": r["s"]}
            for r in self.read(
                "SELECT reviewer, SUM(verdict = 'accept') a, SUM(verdict = 'reject') r, SUM(verdict = 'skip') s "
                "FROM decisions WHERE undone IS NULL GROUP BY reviewer"
            )
        }
        verdicts = self.read(
            "SELECT SUM(verdict = 'accept'), SUM(verdict = 'reject') FROM decisions d "
            "JOIN clips c ON c.num = d.clip_num WHERE d.undone IS NULL AND c.active = 1"
        )[0]
        out = {
            "total": total,
            "done": done,
            "pending": total - done,
            "accepted": verdicts[0] or 0,
            "rejected": verdicts[1] or 0,
            "reviewers": per,
            "agreement": self.agreement(),
        }
        if reviewer is not None:
            out["you"] = per.get(reviewer, {"accept": 0, "reject": 0, "skip": 0})
        return out

    def agreement(self) -> dict[str, Any]:
        """Agreement on the double-reviewed clips: fraction of equal verdicts and Cohen's kappa."""
        rows = self.read(
            "SELECT d.clip_num, d.verdict FROM decisions d JOIN clips c ON c.num = d.clip_num "
            "WHERE c.required > 1 AND d.undone IS NULL AND d.verdict != 'skip' ORDER BY d.id"
        )
        by: dict[int, list[str]] = {}
        for r in rows:
            by.setdefault(r["clip_num"], []).append(r["verdict"])
        pairs = [v[:2] for v in by.values() if len(v) >= 2]
        sampled = self.read("SELECT COUNT(*) FROM clips WHERE required > 1 AND active = 1")[0][0]
        if not pairs:
            return {"sampled": sampled, "pairs": 0, "agreement": None, "kappa": None}
        agree = sum(a == b for a, b in pairs) / len(pairs)
        pa = sum((a == "accept") + (b == "accept") for a, b in pairs) / (2 * len(pairs))
        chance = pa * pa + (1 - pa) * (1 - pa)
        kappa = (agree - chance) / (1 - chance) if chance < 1 else 1.0
        return {"sampled": sampled, "pairs": len(pairs), "agreement": round(agree, 4), "kappa": round(kappa, 4)}


def final_verdicts(db_path: str | Path) -> tuple[dict[str, dict[str, Any]], set[str]]:
    """Read a review database without changing it: ``(clip_id -> verdict, pending clip ids)``.

    A clip is rejected when any reviewer rejected it (reason and note of the first rejection; a double review
    that disagrees counts as a rejection, see docs/review.md), accepted when its reviews are all in and
    accept, pending otherwise.
    """
    c = sqlite3.connect(Path(db_path).resolve().as_uri() + "?mode=ro", uri=True, timeout=30.0)
    c.row_factory = sqlite3.Row
    try:
        clips = c.execute("SELECT num, clip_id, required, reviews FROM clips WHERE active = 1").fetchall()
        rows = c.execute(
            "SELECT clip_num, reviewer, verdict, reason, note FROM decisions "
            "WHERE undone IS NULL AND verdict != 'skip' ORDER BY id"
        ).fetchall()
    finally:
        c.close()
    by: dict[int, list[sqlite3.Row]] = {}
    for r in rows:
        by.setdefault(r["clip_num"], []).append(r)
    verdicts: dict[str, dict[str, Any]] = {}
    pending: set[str] = set()
    for clip in clips:
        ds = by.get(clip["num"], [])
        rej = next((d for d in ds if d["verdict"] == "reject"), None)
        if rej is not None:
            verdicts[clip["clip_id"]] = {
                "verdict": "reject",
                "reason": rej["reason"] or "other",
                "note": rej["note"] or "",
                "reviewer": rej["reviewer"],
            }
        elif len(ds) >= clip["required"]:
            verdicts[clip["clip_id"]] = {"verdict": "accept", "reviewer": ",".join(d["reviewer"] for d in ds)}
        else:
            pending.add(clip["clip_id"])
    return verdicts, pending

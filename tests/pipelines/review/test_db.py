"""The review database: leases, expiry, decisions, undo, idempotent retries, double review, final verdicts."""

from __future__ import annotations

import time

import pytest

from mobjaverse_pipelines.review.db import LeaseLost, NothingToUndo, ReviewDB, final_verdicts


def _db(tmp_path, n=6, lease=600.0, required=None) -> ReviewDB:
    db = ReviewDB(tmp_path / "r.sqlite", lease_seconds=lease)
    db.sync_clips(
        [
            {"clip_id": f"a/{i}", "category": "biped", "priority": 0.0, "required": (required or {}).get(i, 1)}
            for i in range(n)
        ]
    )
    return db


def test_wal_mode_and_full_sync(tmp_path):
    db = _db(tmp_path)
    assert db.read("PRAGMA journal_mode")[0][0] == "wal"
    assert db.read("PRAGMA synchronous")[0][0] == 2  # FULL


def test_reviewers_never_share_a_clip_and_keep_theirs(tmp_path):
    db = _db(tmp_path, n=3)
    a, b, c = db.next_clip("alice"), db.next_clip("bob"), db.next_clip("carol")
    assert len({a.num, b.num, c.num}) == 3
    assert db.next_clip("dave") is None  # all three are leased
    assert db.next_clip("alice").num == a.num  # a reload shows the same clip


def test_expired_lease_returns_to_the_queue(tmp_path):
    db = _db(tmp_path, n=1, lease=0.05)
    a = db.next_clip("alice")
    assert db.next_clip("bob") is None
    time.sleep(0.1)
    b = db.next_clip("bob")
    assert b is not None and b.num == a.num
    with pytest.raises(LeaseLost):  # alice abandoned it; bob holds it now
        db.decide("alice", a.num, "accept")
    db.decide("bob", b.num, "reject", "tearing", "arm")
    assert db.progress()["done"] == 1


def test_decide_undo_and_progress(tmp_path):
    db = _db(tmp_path, n=4)
    first = db.next_clip("alice")
    db.decide("alice", first.num, "accept")
    second = db.next_clip("alice")
    assert second.num != first.num
    db.decide("alice", second.num, "reject", "twisting", None)
    p = db.progress("alice")
    assert (p["done"], p["pending"], p["accepted"], p["rejected"]) == (2, 2, 1, 1)
    assert p["you"] == {"accept": 1, "reject": 1, "skip": 0}
    out = db.undo("alice")
    assert out["clip_id"] == second.clip_id and out["returned"]
    assert db.next_clip("alice").num == second.num  # the undone clip comes back first
    assert db.progress()["done"] == 1
    db.undo("alice")
    with pytest.raises(NothingToUndo):
        db.undo("alice")
    assert db.progress()["done"] == 0
    actions = [r["action"] for r in db.read("SELECT action FROM audit ORDER BY id")]
    assert actions.count("undo") == 2 and "accept" in actions and "reject" in actions


def test_skip_leaves_the_clip_to_others(tmp_path):
    db = _db(tmp_path, n=1)
    a = db.next_clip("alice")
    db.decide("alice", a.num, "skip")
    assert db.next_clip("alice") is None  # not offered to alice again
    assert db.next_clip("bob").num == a.num


def test_retried_action_is_stored_once(tmp_path):
    db = _db(tmp_path, n=2)
    a = db.next_clip("alice")
    one = db.decide("alice", a.num, "accept", action_id="retry-me-0001")
    two = db.decide("alice", a.num, "accept", action_id="retry-me-0001")
    assert one["id"] == two["id"]
    assert len(db.decisions()) == 1
    with pytest.raises(LeaseLost):  # a second decision of the same clip without undo
        db.decide("alice", a.num, "reject", "static")


def test_double_review_and_agreement(tmp_path):
    db = _db(tmp_path, n=3, required={0: 2, 1: 2})
    for who in ("alice", "bob"):
        for _ in range(3):
            lease = db.next_clip(who)
            if lease is None:
                break
            verdict = "reject" if (who == "bob" and lease.clip_id == "a/1") else "accept"
            db.decide(who, lease.num, verdict, "tearing" if verdict == "reject" else None)
    assert db.next_clip("carol") is None
    ag = db.agreement()
    assert ag["sampled"] == 2 and ag["pairs"] == 2 and ag["agreement"] == 0.5
    verdicts, pending = final_verdicts(db.path)
    assert verdicts["a/1"]["verdict"] == "reject" and verdicts["a/1"]["reviewer"] == "bob"
    assert verdicts["a/0"]["verdict"] == "accept" and not pending


def test_sync_keeps_decisions_and_deactivates(tmp_path):
    db = _db(tmp_path, n=3)
    a = db.next_clip("alice")
    db.decide("alice", a.num, "accept")
    db.sync_clips([{"clip_id": "a/1"}, {"clip_id": "a/2"}, {"clip_id": "b/0"}])
    assert db.clip_num(a.clip_id) == a.num
    assert db.progress()["total"] == 3
    assert len(db.decisions()) == 1


def test_sessions_survive_reopening(tmp_path):
    db = _db(tmp_path)
    token, csrf = db.new_session("alice")
    again = ReviewDB(tmp_path / "r.sqlite")
    assert again.session(token) == ("alice", csrf)
    assert again.session("nope") is None
    again.end_session(token)
    assert db.session(token) is None

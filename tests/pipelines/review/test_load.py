"""Load: 8 simulated reviewers over 1,000 clips on 127.0.0.1; no clip with two reviewers, no decision lost.

The p95 latency of the next-clip request is reported (printed and written to test-output/review/load.json);
it is a figure for docs/review.md, not a pass criterion.
"""

from __future__ import annotations

import http.client
import json
import random
import re
import threading
import time

import numpy as np

from mobjaverse.synthetic.defects import make_dataset
from mobjaverse_pipelines.review.db import ReviewDB

REVIEWERS = 8
CLIPS = 1000


class Reviewer:
    """One simulated browser: its own keep-alive connection, session cookie and CSRF token."""

    def __init__(self, port: int, name: str):
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        self.name = name
        self.cookies: dict[str, str] = {}
        page = self.request("GET", "/login")[1].decode()
        login_csrf = re.search(r'name="login-csrf" content="([^"]+)"', page).group(1)
        status, _ = self.request("POST", "/api/login", {"name": name, "csrf": login_csrf})
        assert status == 200
        page = self.request("GET", "/")[1].decode()
        self.csrf = re.search(r'name="csrf-token" content="([^"]+)"', page).group(1)

    def request(self, method: str, path: str, body: dict | None = None) -> tuple[int, bytes]:
        headers = {"Cookie": "; ".join(f"{k}={v}" for k, v in self.cookies.items())}
        if body is not None:
            headers["Content-Type"] = "application/json"
        if method == "POST" and hasattr(self, "csrf"):
            headers["X-CSRF-Token"] = self.csrf
        self.conn.request(method, path, body=None if body is None else json.dumps(body), headers=headers)
        r = self.conn.getresponse()
        data = r.read()
        for k, v in r.getheaders():
            if k.lower() == "set-cookie":
                name, _, rest = v.partition("=")
                self.cookies[name] = rest.split(";", 1)[0]
        return r.status, data


def test_eight_reviewers_thousand_clips(tmp_path, server_factory, output_dir):
    ds = tmp_path / "ds"
    make_dataset(ds, num_clips=CLIPS, num_joints=4, num_frames=8, seed=5, defects=False, row_group_rows=256)
    server = server_factory(ds).start()
    next_ms: list[float] = []
    decide_ms: list[float] = []
    acked: dict[int, tuple[str, str, str]] = {}
    undone: set[int] = set()
    holding: dict[str, str] = {}  # clip -> reviewer while it is on a reviewer's screen
    violations: list[str] = []
    lock = threading.Lock()
    errors: list[BaseException] = []

    def work(name: str, seed: int):
        try:
            rng = random.Random(seed)
            rv = Reviewer(server.port, name)
            while True:
                t0 = time.perf_counter()
                status, data = rv.request("POST", "/api/next", {})
                next_ms.append(1e3 * (time.perf_counter() - t0))
                assert status == 200, data
                clip = json.loads(data)["clip"]
                if clip is None:
                    return
                cid = clip["clip_id"]
                with lock:
                    other = holding.get(cid)
                    if other is not None and other != name:
                        violations.append(f"{cid} shown to {name} while {other} has it")
                    holding[cid] = name
                verdict = "reject" if rng.random() < 0.2 else "accept"
                body = {"num": clip["num"], "verdict": verdict, "action_id": f"{name}-{rng.getrandbits(64):016x}"}
                if verdict == "reject":
                    body["reason"] = rng.choice(["tearing", "twisting", "static"])
                with lock:  # released before the answer: the server frees the lease inside the same commit
                    holding.pop(cid, None)
                t0 = time.perf_counter()
                status, data = rv.request("POST", "/api/decide", body)
                decide_ms.append(1e3 * (time.perf_counter() - t0))
                assert status == 200, data
                out = json.loads(data)
                with lock:
                    acked[out["decision"]] = (name, cid, verdict)
                if rng.random() < 0.03:  # change one's mind now and then
                    status, data = rv.request("POST", "/api/undo", {})
                    assert status == 200, data
                    with lock:
                        undone.add(out["decision"])
        except BaseException as e:  # surfaced in the main thread
            errors.append(e)

    t0 = time.perf_counter()
    threads = [threading.Thread(target=work, args=(f"reviewer{k}", k)) for k in range(REVIEWERS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(600)
    wall = time.perf_counter() - t0
    assert not errors, errors[0]
    assert not violations, violations[:5]
    server.kill()

    db = ReviewDB(ds / "review" / "review.sqlite")
    rows = {r["id"]: r for r in db.decisions(include_undone=True)}
    for did, (who, cid, verdict) in acked.items():  # every acknowledged decision is stored as sent
        r = rows[did]
        assert (r["reviewer"], r["clip_id"], r["verdict"]) == (who, cid, verdict)
        assert (r["undone"] is not None) == (did in undone)
    active = [r for r in rows.values() if r["undone"] is None]
    assert sorted(r["clip_id"] for r in active) == sorted({r["clip_id"] for r in active})  # one per clip
    assert len(active) == CLIPS and db.progress()["pending"] == 0
    figures = {
        "reviewers": REVIEWERS,
        "clips": CLIPS,
        "decisions": len(acked),
        "undone": len(undone),
        "wall_seconds": round(wall, 2),
        "next_requests": len(next_ms),
        "next_p50_ms": round(float(np.percentile(next_ms, 50)), 2),
        "next_p95_ms": round(float(np.percentile(next_ms, 95)), 2),
        "decide_p95_ms": round(float(np.percentile(decide_ms, 95)), 2),
    }
    (output_dir / "load.json").write_text(json.dumps(figures, indent=1))
    print("review load test:", figures)

"""The VLM judge against hostile chat servers on 127.0.0.1: bytes and header lines trickled under the
per-read timeout, replies nested 100,000 deep or whose content is not text, braces by the thousand, and a
redirect to another host that would receive the key."""

from __future__ import annotations

import json
import time

import numpy as np

from mobjaverse import synthetic
from mobjaverse_pipelines.vlm import JudgeRequest, make_judge

from . import hostile_http as h

KEY = "sk-hostile-test-key"
GOOD = {"label": "static_or_broken", "confidence": 0.9, "category": "biped", "rationale": "fine"}


def _request(i: int) -> JudgeRequest:
    clip = synthetic.make_clip(i, num_joints=6, num_frames=8, seed=4)
    return JudgeRequest(clip, np.full((1, 2, 16, 16, 3), 128, np.uint8), np.zeros((1, 2, 16, 16), bool))


def _judge(server: h.HostileServer, monkeypatch, **kw):
    monkeypatch.setenv("HOSTILE_VLM_KEY", KEY)
    opts = {
        "base_url": server.url("/v1"),
        "model": "hostile",
        "api_key_env": "HOSTILE_VLM_KEY",
        "concurrency": 4,
        "timeout_s": 1.5,
        "max_retries": 0,
        "backoff_s": 0.01,
        "parse_retries": 0,
    }
    opts.update(kw)
    return make_judge("openai", opts)


def _timed(judge, requests):
    t0 = time.monotonic()
    verdicts = judge.judge_many(requests)
    return verdicts, time.monotonic() - t0


def test_slow_bytes_are_cut_at_the_request_deadline(monkeypatch):
    reply = json.dumps({"choices": [{"message": {"content": json.dumps(GOOD)}}]}).encode()
    with h.HostileServer({"/v1/chat/completions": h.slow_bytes(reply, every_s=0.3)}) as server:
        (v,), wall = _timed(_judge(server, monkeypatch), [_request(0)])
    assert v.label == "vlm_error" and not v.final, v
    assert wall < 1.5 + 4.0, f"timeout_s 1.5 held the request {wall:.1f} s"


def test_slow_header_lines_are_cut_at_the_request_deadline(monkeypatch):
    with h.HostileServer({"/v1/chat/completions": h.slow_headers(lines=60, every_s=0.3)}) as server:
        (v,), wall = _timed(_judge(server, monkeypatch), [_request(0)])
    assert v.label == "vlm_error" and not v.final, v
    assert wall < 1.5 + 4.0, f"timeout_s 1.5 held the request {wall:.1f} s"


def test_hostile_replies_cost_one_clip_each(monkeypatch):
    """Deep nesting, non-text content and a brace flood: each is that clip's ``vlm_unparseable``; the clips
    around them keep their own answers."""
    requests = [_request(i) for i in range(6)]
    ids = [r.clip_id for r in requests]
    hostile = {
        ids[1]: h.body(h.nested_json(100_000)),  # the HTTP body itself
        ids[2]: h.body(b'{"choices": [{"message": {"content": ' + h.nested_json(100_000) + b"}}]}"),
        ids[3]: h.chat({"label": "static_or_broken"}),  # content is a JSON object, not text
        ids[4]: h.chat("{" * 65536),
        ids[5]: h.chat('{"a":' * 20000 + "1" + "}" * 20000),
    }
    with h.HostileServer({"/v1/chat/completions": h.by_clip(hostile, h.chat(json.dumps(GOOD)))}) as server:
        verdicts, wall = _timed(_judge(server, monkeypatch, timeout_s=10.0), requests)
    v = {x.clip_id: x for x in verdicts}
    assert v[ids[0]].label == "static_or_broken" and v[ids[0]].final
    for cid in ids[1:]:
        assert v[cid].label == "vlm_unparseable" and v[cid].final, (cid, v[cid])
    assert wall < 30.0, f"six replies took {wall:.1f} s to parse"


def test_redirects_are_not_followed_and_the_key_stays_home(monkeypatch):
    with h.HostileServer({"/steal": h.chat(json.dumps(GOOD))}) as elsewhere:
        with h.HostileServer({"/v1/chat/completions": h.redirect(elsewhere.url("/steal"))}) as server:
            for status in ("302 Found", "307 Temporary Redirect", "308 Permanent Redirect"):
                server.routes["/v1/chat/completions"] = h.redirect(elsewhere.url("/steal"), status)
                (v,), _ = _timed(_judge(server, monkeypatch), [_request(0)])
                assert v.label == "vlm_error" and not v.final, (status, v)
                assert "30" in v.rationale
            assert all(s.headers.get("authorization") == f"Bearer {KEY}" for s in server.seen)
    assert elsewhere.seen == [], [s.headers for s in elsewhere.seen]


def test_short_and_endless_replies_fail_the_request(monkeypatch):
    """A body shorter than its length is a failed request, not a truncated answer; an endless one stops at the
    reply cap."""
    reply = json.dumps({"choices": [{"message": {"content": json.dumps(GOOD)}}]}).encode()
    routes = {
        "/short/chat/completions": h.short_body(reply[: len(reply) // 2], len(reply)),
        "/endless/chat/completions": h.endless(chunk=b" " * 65536),
    }
    with h.HostileServer(routes) as server:
        for base in ("/short", "/endless"):
            judge = _judge(server, monkeypatch, base_url=server.url(base), timeout_s=10.0)
            (v,), wall = _timed(judge, [_request(0)])
            assert v.label == "vlm_error" and not v.final, (base, v)
            assert wall < 10.0, (base, wall)

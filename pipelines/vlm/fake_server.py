"""A fake OpenAI-compatible chat-completions server on 127.0.0.1, for the judge's tests and benchmark.

It speaks the protocol the real client uses (``POST /v1/chat/completions``, a JSON body with ``messages``
whose user content holds text and ``image_url`` parts) and answers from a script: for each clip id (found in
the prompt text as ``Clip: <id> (``) a list of actions, consumed one per request, then ``default``:

* ``dynamic`` / ``static``: a well-formed answer with that label (and ``category``);
* ``429`` (with ``Retry-After: 0``), ``500``, ``503``: that status;
* ``slow``: sleeps ``slow_s`` (longer than the client's timeout) before answering ``dynamic``;
* ``garbage``: a 200 whose message is prose with no JSON; ``badjson``: a 200 whose body is not JSON;
* ``badlabel``: a JSON answer with a label outside the schema.

Every reply waits ``latency_s`` first. It counts requests per clip and the most requests in flight at once,
checks that each request carries at least one image, binds 127.0.0.1 only and stops after ``max_requests``.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections import Counter, defaultdict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

CLIP_RE = re.compile(r"Clip: (\S+) \(")


class FakeVLM:
    def __init__(
        self,
        script: dict[str, list[str]] | None = None,
        default: str = "dynamic",
        latency_s: float = 0.0,
        slow_s: float = 2.0,
        max_requests: int = 10000,
        category: str = "biped",
    ):
        self.script = defaultdict(list, {k: list(v) for k, v in (script or {}).items()})
        self.default, self.latency_s, self.slow_s = default, latency_s, slow_s
        self.max_requests, self.category = max_requests, category
        self.counts: Counter[str] = Counter()
        self.total = 0
        self.in_flight = 0
        self.max_in_flight = 0
        self.images_seen: list[int] = []
        self.auth: list[str | None] = []
        self._lock = threading.Lock()
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def __enter__(self) -> FakeVLM:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()

    def _next(self, clip: str) -> str:
        with self._lock:
            self.counts[clip] += 1
            self.total += 1
            if self.total > self.max_requests:
                return "500"
            return self.script[clip].pop(0) if self.script[clip] else self.default

    def _handler(self):
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def _send(self, code: int, body: bytes, headers: dict[str, str] | None = None):
                self._done()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                try:
                    self.wfile.write(body)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (timeout)
                    pass

            def do_POST(self):
                if self.path.rstrip("/") != "/v1/chat/completions":
                    return self._send(404, b'{"error": "not found"}')
                n = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(min(n, 64 << 20)))
                parts = body["messages"][-1]["content"]
                text = " ".join(p.get("text", "") for p in parts if p.get("type") == "text")
                images = sum(
                    1
                    for p in parts
                    if p.get("type") == "image_url" and p["image_url"]["url"].startswith("data:image/png;base64,")
                )
                m = CLIP_RE.search(text)
                clip = m.group(1) if m else "?"
                with fake._lock:
                    fake.in_flight += 1
                    fake.max_in_flight = max(fake.max_in_flight, fake.in_flight)
                    fake.images_seen.append(images)
                    fake.auth.append(self.headers.get("Authorization"))
                self._counted = True
                try:
                    action = fake._next(clip)
                    time.sleep(fake.latency_s)
                    if images == 0:
                        return self._send(400, b'{"error": "no image"}')
                    self._act(action, body.get("model", ""))
                finally:
                    self._done()

            def _done(self):
                # a request stops being in flight once its answer is ready (before it is written, so that a
                # client that sends the next request at once is not counted twice)
                if getattr(self, "_counted", False):
                    self._counted = False
                    with fake._lock:
                        fake.in_flight -= 1

            def _act(self, action: str, model: str):
                if action in ("429", "500", "503"):
                    return self._send(int(action), b'{"error": "try again"}', {"Retry-After": "0"})
                if action == "badjson":
                    return self._send(200, b"<html>not json</html>")
                if action == "slow":
                    time.sleep(fake.slow_s)
                    action = "dynamic"
                if action == "garbage":
                    content = "Looks like it is moving, I suppose."
                elif action == "badlabel":
                    content = json.dumps({"label": "maybe", "confidence": 0.5, "rationale": "?"})
                else:
                    label = "dynamic_meaningful" if action == "dynamic" else "static_or_broken"
                    content = (
                        "```json\n"
                        + json.dumps(
                            {
                                "label": label,
                                "confidence": 0.9,
                                "category": fake.category,
                                "rationale": f"fake says {label}",
                            }
                        )
                        + "\n```"
                    )
                reply = {
                    "id": "fake",
                    "object": "chat.completion",
                    "model": model,
                    "choices": [
                        {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
                    ],
                }
                self._send(200, json.dumps(reply).encode())

        return Handler

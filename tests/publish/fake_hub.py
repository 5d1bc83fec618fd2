"""A fake Hugging Face Hub on 127.0.0.1 for upload tests: repository creation, preupload and commit endpoints.

It keeps what a commit uploads (path -> bytes) in memory; every file is declared a regular (non-LFS) upload, so
the client sends it inline in the NDJSON commit. The serving loop is bounded (``max_requests``) and binds only
the loopback address.
"""

from __future__ import annotations

import base64
import json
import re
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer


class FakeHub:
    def __init__(self, max_requests: int = 200):
        self.repos: dict[str, dict] = {}
        self.files: dict[str, dict[str, bytes]] = {}
        self.requests: list[str] = []
        self.card_headers: list[dict] = []
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def _send(self, code: int, body: dict):
                data = json.dumps(body).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def _body(self) -> bytes:
                n = int(self.headers.get("Content-Length") or 0)
                return self.rfile.read(n) if n else b""

            def do_GET(self):
                hub.requests.append(f"GET {self.path}")
                self._send(404, {"error": "not found"})

            def do_POST(self):
                hub.requests.append(f"POST {self.path}")
                body = self._body()
                if self.path == "/api/repos/create":
                    req = json.loads(body)
                    repo = f"{req['organization']}/{req['name']}" if req.get("organization") else req["name"]
                    hub.repos[repo] = req
                    return self._send(200, {"url": f"{hub.url}/datasets/{repo}", "name": repo})
                if self.path == "/api/validate-yaml":  # the card's header: refuse what does not parse
                    import yaml

                    req = json.loads(body)
                    hub.card_headers.append(req)
                    try:
                        head = yaml.safe_load(req["content"].split("---")[1])
                    except (yaml.YAMLError, IndexError) as e:
                        return self._send(400, {"error": f"bad YAML: {e}"})
                    if not isinstance(head, dict) or "configs" not in head:
                        return self._send(400, {"error": "no configs in the header"})
                    return self._send(200, {"warnings": []})
                m = re.fullmatch(r"/api/datasets/(.+)/(preupload|commit)/([^/?]+)(\?.*)?", self.path)
                if not m:
                    return self._send(404, {"error": f"unknown endpoint {self.path}"})
                repo, kind = m.group(1), m.group(2)
                if repo not in hub.repos:
                    return self._send(404, {"error": f"no repository {repo}"})
                if kind == "preupload":
                    files = json.loads(body)["files"]
                    return self._send(200, {"files": [{"path": f["path"], "uploadMode": "regular",
                                                       "shouldIgnore": False} for f in files]})  # fmt: skip
                store = hub.files.setdefault(repo, {})
                for line in body.decode().splitlines():
                    item = json.loads(line) if line.strip() else {}
                    if item.get("key") == "file":
                        v = item["value"]
                        store[v["path"]] = base64.b64decode(v["content"]) if v.get("encoding") == "base64" \
                            else v["content"].encode()
                return self._send(200, {"commitUrl": f"{hub.url}/datasets/{repo}/commit/{'1' * 40}",
                                        "commitOid": "1" * 40, "success": True})  # fmt: skip

        self.server = HTTPServer(("127.0.0.1", 0), Handler)
        self.server.timeout = 0.2
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self._stop = threading.Event()

        def loop():
            for _ in range(max_requests * 50):  # bounded: at most this many polls
                if self._stop.is_set():
                    break
                self.server.handle_request()

        self._thread = threading.Thread(target=loop, daemon=True)

    def __enter__(self) -> FakeHub:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.server.server_close()

"""A fake Hugging Face Hub on 127.0.0.1: repository creation, preupload and commit endpoints (uploads), and the
read routes ``HfFileSystem`` uses (repository revision, tree listing, paths-info, ``resolve`` downloads with
byte ranges), so ``hf://`` URLs can be read and written end to end.

It keeps each repository's files (path -> bytes) in memory; every file is declared a regular (non-LFS, non-Xet)
upload, so the client sends it inline in the NDJSON commit, and a commit may delete files and folders. Folders
are implied by the files' paths, as on the Hub. The serving loop is bounded (``max_requests``) and binds only
the loopback address.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer
from urllib.parse import parse_qs, unquote, urlsplit

_SHA = "1" * 40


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

            def _missing(self, code: str, message: str):
                data = json.dumps({"error": message}).encode()
                self.send_response(404)
                self.send_header("Content-Type", "application/json")
                self.send_header("X-Error-Code", code)
                self.send_header("X-Error-Message", message)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def _bytes(self, data: bytes):
                start, end, code = 0, len(data), 200
                m = re.fullmatch(r"bytes=(\d*)-(\d*)", self.headers.get("Range") or "")
                if m and data:
                    start = int(m.group(1) or 0)
                    end = min(len(data), int(m.group(2)) + 1) if m.group(2) else len(data)
                    code = 206
                body = data[start:end]
                self.send_response(code)
                self.send_header("Content-Type", "application/octet-stream")
                self.send_header("Content-Length", str(len(body)))
                self.send_header("ETag", f'"{hashlib.sha1(data).hexdigest()}"')
                if code == 206:
                    self.send_header("Content-Range", f"bytes {start}-{max(start, end - 1)}/{len(data)}")
                self.end_headers()
                if self.command != "HEAD":
                    self.wfile.write(body)

            def do_HEAD(self):
                self.do_GET()

            def do_GET(self):
                hub.requests.append(f"{self.command} {self.path}")
                url = urlsplit(self.path)
                path, query = unquote(url.path), parse_qs(url.query)
                m = re.fullmatch(r"/api/datasets/([^/]+/[^/]+)(?:/(revision|tree)/([^/]+)(?:/(.*))?)?", path)
                if m:
                    repo, kind, inner = m.group(1), m.group(2), (m.group(4) or "").strip("/")
                    if repo not in hub.repos:
                        return self._missing("RepoNotFound", f"no repository {repo}")
                    if kind != "tree":
                        return self._send(
                            200,
                            {
                                "id": repo,
                                "sha": _SHA,
                                "private": False,
                                "siblings": [{"rfilename": f} for f in sorted(hub.files.get(repo, {}))],
                            },
                        )
                    recursive = (query.get("recursive") or ["false"])[0].lower() == "true"
                    entries = hub.tree(repo, inner, recursive)
                    if entries is None:
                        return self._missing("EntryNotFound", f"{inner} does not exist in {repo}")
                    return self._send(200, entries)
                m = re.fullmatch(r"/datasets/([^/]+/[^/]+)/resolve/([^/]+)/(.+)", path)
                if m and m.group(1) in hub.repos:
                    data = hub.files.get(m.group(1), {}).get(m.group(3))
                    if data is None:
                        return self._missing("EntryNotFound", f"{m.group(3)} does not exist")
                    return self._bytes(data)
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
                m = re.fullmatch(r"/api/datasets/([^/]+/[^/]+)/paths-info/([^/?]+)", urlsplit(self.path).path)
                if m:
                    if m.group(1) not in hub.repos:
                        return self._missing("RepoNotFound", f"no repository {m.group(1)}")
                    paths = parse_qs(body.decode()).get("paths", [])  # a form, as the client posts it
                    out = [hub.entry(m.group(1), p.strip("/")) for p in paths]
                    return self._send(200, [e for e in out if e is not None])
                m = re.fullmatch(r"/api/datasets/(.+)/(preupload|commit)/([^/?]+)(\?.*)?", self.path)
                if not m:
                    return self._send(404, {"error": f"unknown endpoint {self.path}"})
                repo, kind = m.group(1), m.group(2)
                if repo not in hub.repos:
                    return self._send(404, {"error": f"no repository {repo}"})
                if kind == "preupload":
                    files = json.loads(body)["files"]
                    return self._send(
                        200,
                        {
                            "files": [
                                {"path": f["path"], "uploadMode": "regular", "shouldIgnore": False} for f in files
                            ]
                        },
                    )
                store = hub.files.setdefault(repo, {})
                for line in body.decode().splitlines():
                    item = json.loads(line) if line.strip() else {}
                    if item.get("key") == "file":
                        v = item["value"]
                        store[v["path"]] = (
                            base64.b64decode(v["content"]) if v.get("encoding") == "base64" else v["content"].encode()
                        )
                    elif item.get("key") == "deletedFile":
                        store.pop(item["value"]["path"], None)
                    elif item.get("key") == "deletedFolder":
                        folder = item["value"]["path"].strip("/") + "/"
                        for f in [f for f in store if f.startswith(folder)]:
                            del store[f]
                hub.commits += 1
                return self._send(
                    200,
                    {
                        "commitUrl": f"{hub.url}/datasets/{repo}/commit/{'1' * 40}",
                        "commitOid": "1" * 40,
                        "success": True,
                    },
                )

        self.commits = 0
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

    def entry(self, repo: str, path: str) -> dict | None:
        """The tree entry of ``path`` in ``repo`` (a file, or a folder some file lies in), or None."""
        files = self.files.get(repo, {})
        if path in files:
            data = files[path]
            return {"type": "file", "path": path, "size": len(data), "oid": hashlib.sha1(data).hexdigest()}
        if path and any(f.startswith(path + "/") for f in files):
            return {"type": "directory", "path": path, "oid": hashlib.sha1(path.encode()).hexdigest()}
        return None

    def tree(self, repo: str, folder: str, recursive: bool) -> list[dict] | None:
        """The Hub's listing of ``folder`` (direct children, or everything below it); None when it is absent."""
        prefix = folder + "/" if folder else ""
        below = [f[len(prefix) :] for f in self.files.get(repo, {}) if f.startswith(prefix)]
        if folder and not below:
            return None
        names = set()
        for rel in below:
            parts = rel.split("/")
            for k in range(1, len(parts) + 1 if recursive else 2):
                names.add("/".join(parts[:k]))
        return [self.entry(repo, prefix + n) for n in sorted(names)]

    def __enter__(self) -> FakeHub:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.server.server_close()

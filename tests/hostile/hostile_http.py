"""Hostile HTTP servers on 127.0.0.1 for the clients that talk to the network (the VLM judge, fetch).

:class:`HostileServer` answers each path with a behaviour that writes raw bytes to the socket, so it can do
what a well-behaved server library would not: trickle a body a byte at a time, send header lines seconds
apart, stream without end, promise more bytes than it sends, nest JSON 100,000 deep, redirect to another
host or to ``file://``. Every behaviour is bounded (a byte and a time ceiling) and stops when the client goes
away, so a client that fails to cut it costs the test its ceiling, never a hang. Every request is recorded
(path and headers), so a test can check where a key was sent.
"""

from __future__ import annotations

import json
import socket
import socketserver
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

CEILING_S = 30.0  # no behaviour writes for longer than this
CEILING_BYTES = 512 << 20  # nor more than this


@dataclass
class Seen:
    method: str
    path: str
    headers: dict[str, str]
    body: bytes = b""


Behaviour = Callable[[socket.socket, Seen], None]


@dataclass
class HostileServer:
    """A threading TCP server on 127.0.0.1; ``routes`` maps a path to its behaviour (404 otherwise)."""

    routes: dict[str, Behaviour] = field(default_factory=dict)
    seen: list[Seen] = field(default_factory=list)

    def __post_init__(self):
        outer = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self):
                self.request.settimeout(CEILING_S)
                try:
                    req = _read_request(self.request)
                except (OSError, ValueError):
                    return
                outer.seen.append(req)
                fn = outer.routes.get(req.path.split("?", 1)[0], not_found)
                try:
                    fn(self.request, req)
                except OSError:  # the client hung up: what it was meant to do
                    pass

        class Server(socketserver.ThreadingTCPServer):
            daemon_threads = True
            allow_reuse_address = True

        self._server = Server(("127.0.0.1", 0), Handler)
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    @property
    def port(self) -> int:
        return self._server.server_address[1]

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def __enter__(self) -> HostileServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._server.shutdown()
        self._server.server_close()


def _read_request(sock: socket.socket) -> Seen:
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            raise ValueError("client closed before its headers")
        data += chunk
        if len(data) > 1 << 20:
            raise ValueError("headers too long")
    head, _, rest = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    method, path, _ = lines[0].split(" ", 2)
    headers = {}
    for line in lines[1:]:
        k, _, v = line.partition(":")
        headers[k.strip().lower()] = v.strip()
    want = min(int(headers.get("content-length", "0") or 0), 64 << 20)
    while len(rest) < want:
        chunk = sock.recv(65536)
        if not chunk:
            break
        rest += chunk
    return Seen(method, path, headers, rest[:want])


def _head(status: str, headers: dict[str, str]) -> bytes:
    lines = [f"HTTP/1.1 {status}"] + [f"{k}: {v}" for k, v in headers.items()] + ["Connection: close", "", ""]
    return "\r\n".join(lines).encode("latin-1")


# -- behaviours ------------------------------------------------------------------------------------------
def not_found(sock: socket.socket, req: Seen) -> None:
    sock.sendall(_head("404 Not Found", {"Content-Length": "0"}))


def body(data: bytes, content_type: str = "application/json", status: str = "200 OK") -> Behaviour:
    """An honest reply: ``data`` with its length."""

    def send(sock: socket.socket, req: Seen) -> None:
        sock.sendall(_head(status, {"Content-Type": content_type, "Content-Length": str(len(data))}) + data)

    return send


def chat(content) -> Behaviour:
    """A chat completion whose message content is ``content`` (any JSON value)."""
    reply = {"choices": [{"message": {"role": "assistant", "content": content}}]}
    return body(json.dumps(reply).encode())


def slow_bytes(data: bytes, every_s: float = 0.5) -> Behaviour:
    """Headers at once, then the body one byte every ``every_s``: each read is quick, the whole is not."""

    def send(sock: socket.socket, req: Seen) -> None:
        sock.sendall(_head("200 OK", {"Content-Type": "application/json", "Content-Length": str(len(data))}))
        t0 = time.monotonic()
        for k in range(len(data)):
            if time.monotonic() - t0 > CEILING_S:
                return
            sock.sendall(data[k : k + 1])
            time.sleep(every_s)

    return send


def slow_headers(lines: int = 60, every_s: float = 0.5) -> Behaviour:
    """The status line, then one header line every ``every_s``."""

    def send(sock: socket.socket, req: Seen) -> None:
        sock.sendall(b"HTTP/1.1 200 OK\r\n")
        t0 = time.monotonic()
        for k in range(lines):
            if time.monotonic() - t0 > CEILING_S:
                return
            sock.sendall(f"X-Filler-{k}: {'x' * 10}\r\n".encode())
            time.sleep(every_s)
        sock.sendall(b"Content-Length: 2\r\nConnection: close\r\n\r\n{}")

    return send


def endless(chunk: bytes = b"\0" * 65536, chunked: bool = True, length: int | None = None) -> Behaviour:
    """A body that does not end (up to the ceilings): chunked, or with no length and no end, or lying about
    its ``length``."""

    def send(sock: socket.socket, req: Seen) -> None:
        headers = {"Content-Type": "application/octet-stream"}
        if chunked:
            headers["Transfer-Encoding"] = "chunked"
        elif length is not None:
            headers["Content-Length"] = str(length)
        sock.sendall(_head("200 OK", headers))
        sent, t0 = 0, time.monotonic()
        while sent < CEILING_BYTES and time.monotonic() - t0 < CEILING_S:
            sock.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk) if chunked else chunk)
            sent += len(chunk)
        if chunked:
            sock.sendall(b"0\r\n\r\n")

    return send


def short_body(data: bytes, claimed: int) -> Behaviour:
    """``Content-Length: claimed`` and then only ``data`` before closing."""

    def send(sock: socket.socket, req: Seen) -> None:
        sock.sendall(_head("200 OK", {"Content-Type": "application/octet-stream", "Content-Length": str(claimed)}))
        sock.sendall(data)
        sock.shutdown(socket.SHUT_WR)

    return send


def redirect(location: str, status: str = "302 Found") -> Behaviour:
    def send(sock: socket.socket, req: Seen) -> None:
        sock.sendall(_head(status, {"Location": location, "Content-Length": "0"}))

    return send


def nested_json(depth: int = 100_000) -> bytes:
    """A JSON array nested ``depth`` levels deep."""
    return b"[" * depth + b"]" * depth


def by_clip(behaviours: dict[str, Behaviour], default: Behaviour) -> Behaviour:
    """The behaviour of the clip a judge's request names (``Clip: <id> (`` in its prompt), else ``default``."""

    def send(sock: socket.socket, req: Seen) -> None:
        text = req.body.decode("utf-8", "replace")
        for clip_id, fn in behaviours.items():
            if f"Clip: {clip_id} (" in text:
                return fn(sock, req)
        return default(sock, req)

    return send

"""Hostile requests to a running review server (a child process on 127.0.0.1): bodies larger than any route
takes, sent before signing in, declared or chunked; clip numbers past SQLite's integers; decisions on clips
the reviewer does not hold; names with control characters."""

from __future__ import annotations

import http.client
import json
import re
import socket
import time

import pytest

pytest.importorskip("starlette", reason="needs the review extra (pip install 'mobjaverse[review]')")
pytest.importorskip("uvicorn", reason="needs the review extra (pip install 'mobjaverse[review]')")

from mobjaverse.synthetic.defects import make_dataset  # noqa: E402
from tests.pipelines.review.conftest import Server  # noqa: E402

ROUTES = [
    ("POST", "/api/login"),
    ("POST", "/api/logout"),
    ("POST", "/api/next"),
    ("POST", "/api/decide"),
    ("POST", "/api/undo"),
    ("GET", "/api/progress"),
    ("GET", "/login"),
    ("GET", "/api/clips/0/model.glb"),
]
ANSWER_S = 5.0  # a refusal comes at once; before the cap, the server waited for the whole body


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("review")
    make_dataset(root / "ds", num_clips=6, num_joints=4, num_frames=8, seed=2, defects=False)
    s = Server(root / "ds", root / "server.log").start()
    yield s
    s.stop()


class Client:
    """One browser-like session: its cookies and, once signed in, its CSRF token."""

    def __init__(self, port: int):
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        self.cookies: dict[str, str] = {}
        self.csrf: str | None = None

    def request(self, method: str, path: str, body: dict | None = None) -> tuple[int, bytes]:
        headers = {"Cookie": "; ".join(f"{k}={v}" for k, v in self.cookies.items())}
        if body is not None:
            headers["Content-Type"] = "application/json"
        if self.csrf:
            headers["X-CSRF-Token"] = self.csrf
        self.conn.request(method, path, body=None if body is None else json.dumps(body), headers=headers)
        r = self.conn.getresponse()
        data = r.read()
        for k, v in r.getheaders():
            if k.lower() == "set-cookie":
                name, _, rest = v.partition("=")
                self.cookies[name] = rest.split(";", 1)[0]
        return r.status, data

    def sign_in(self, name: str) -> int:
        page = self.request("GET", "/login")[1].decode()
        token = re.search(r'name="login-csrf" content="([^"]+)"', page).group(1)
        status, _ = self.request("POST", "/api/login", {"name": name, "csrf": token})
        if status == 200:
            page = self.request("GET", "/")[1].decode()
            self.csrf = re.search(r'name="csrf-token" content="([^"]+)"', page).group(1)
        return status


def _status_line(sock: socket.socket) -> bytes:
    sock.settimeout(ANSWER_S)
    data = b""
    while b"\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk:
            break
        data += chunk
    return data.split(b"\r\n", 1)[0]


@pytest.mark.parametrize("method,path", ROUTES)
def test_declared_large_body_refused_before_it_is_read(server, method, path):
    """400 MB declared, not one byte sent, no session: the answer is 413 at once, not a wait for the body."""
    with socket.create_connection(("127.0.0.1", server.port)) as s:
        s.sendall(
            f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            f"Content-Length: {400 << 20}\r\n\r\n".encode()
        )
        assert b" 413 " in _status_line(s) + b" "


def test_chunked_body_cut_at_the_cap(server):
    """A chunked body without a length is read only up to the cap: 413 before the sender has finished."""
    with socket.create_connection(("127.0.0.1", server.port)) as s:
        s.sendall(
            b"POST /api/login HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n"
        )
        chunk = b"%x\r\n%s\r\n" % (65536, b"{" * 65536)
        s.settimeout(ANSWER_S)
        sent = 0
        deadline = time.monotonic() + ANSWER_S
        refused = False
        while sent < (64 << 20) and time.monotonic() < deadline:  # 64 MB at most, never forever
            try:
                s.sendall(chunk)
            except OSError:  # the server closed the connection after its answer
                refused = True
                break
            sent += len(chunk)
            s.setblocking(False)
            try:
                if s.recv(4096, socket.MSG_PEEK):
                    refused = True
                    break
            except BlockingIOError:
                pass
            finally:
                s.setblocking(True)
                s.settimeout(ANSWER_S)
        assert refused, "the server kept reading a body far over its cap"
        assert sent < (4 << 20)
        try:
            assert b" 413 " in _status_line(s) + b" "
        except ConnectionResetError:
            pass  # the answer was sent and the connection reset under the unread rest: still refused


def test_clip_numbers_past_sqlite_integers_are_4xx(server):
    c = Client(server.port)
    assert c.sign_in("overflow") == 200
    for num in (10**30, 2**63, -1):
        status, _ = c.request("POST", "/api/decide", {"num": num, "verdict": "accept"})
        assert status == 400, (num, status)
    for num in (10**30, 2**63):
        assert c.request("GET", f"/api/clips/{num}/model.glb")[0] == 404
        assert c.request("GET", f"/api/clips/{num}/preview/gif")[0] == 404


def test_only_the_held_clip_can_be_decided(server):
    c = Client(server.port)
    assert c.sign_in("holder") == 200
    status, data = c.request("POST", "/api/next", {})
    held = json.loads(data)["clip"]["num"]
    other = next(n for n in (held + 1, held - 1) if n >= 1)
    status, data = c.request("POST", "/api/decide", {"num": other, "verdict": "accept"})
    assert status == 409, data
    status, data = c.request("POST", "/api/decide", {"num": held, "verdict": "accept"})
    assert status == 200, data
    c.request("POST", "/api/undo", {})  # leave the queue as it was for the other tests


@pytest.mark.parametrize("name", ["alice\n", "alice\r\n", "alice\x00", "al\tice", "alice\u2028"])
def test_names_with_control_characters_are_refused(server, name):
    c = Client(server.port)
    assert c.sign_in(name) == 400

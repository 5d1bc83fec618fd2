"""The review web app (Starlette, served by uvicorn): sign-in, the queue, one clip at a time, decisions.

Security model (docs/review.md): only the configured Host names are served (no DNS rebinding); the session
cookie is HttpOnly and SameSite=Strict and only its SHA-256 is stored; every state change is a POST carrying
the session's CSRF token in ``X-CSRF-Token`` (sign-in: a double-submit token), and a cross-origin ``Origin``
is refused. Clips are addressed by their queue number, an integer looked up in the database, so no string
from a request names a file; static files are read from the package once at start-up into memory and
served by name from that table only.
"""

from __future__ import annotations

import hmac
import json
import logging
import re
import secrets
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import JSONResponse, RedirectResponse, Response
from starlette.routing import Route

from mobjaverse import viewer
from mobjaverse.shards import ShardReader
from mobjaverse_schemas import layout

from . import previews
from .auth import Auth, valid_name
from .db import LeaseLost, NothingToUndo, ReviewDB
from .queue import Source, vlm_of

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"
COOKIE, LOGIN_COOKIE = "mj_review", "mj_login"
DEFAULT_REASONS = ("tearing", "twisting", "implausible_structure", "static", "other")
_ACTION_RE = re.compile(r"[A-Za-z0-9_-]{8,64}")
#: the largest request body any route accepts; a longer one is refused before routing or sign-in
MAX_BODY = 16384
#: clip numbers are SQLite integers: a larger number names no clip (and would overflow the query)
_MAX_NUM = 2**63 - 1
_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html", ".txt": "text/plain"}
_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; media-src 'self' blob:; connect-src 'self' blob:; object-src 'none'; "
    "base-uri 'none'; frame-ancestors 'none'; form-action 'self'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


@dataclass
class AppConfig:
    """Options of one review server (``mobjaverse review`` builds it from its arguments)."""

    reasons: tuple[str, ...] = DEFAULT_REASONS
    auth: Auth = field(default_factory=Auth)
    secure_cookies: bool = False  # set behind an HTTPS proxy
    glb_cache: int = 16
    #: Host header values served (no port); anything else is refused, which defeats DNS rebinding
    allowed_hosts: tuple[str, ...] = ("127.0.0.1", "localhost", "::1", "[::1]")


def _load_static() -> dict[str, tuple[bytes, str]]:
    """Every file the pages may load, read once from the package: name -> (bytes, content type)."""
    files: dict[str, tuple[bytes, str]] = {}
    for p in sorted(STATIC_DIR.iterdir()):
        if p.is_file() and p.suffix in _TYPES:
            files[p.name] = (p.read_bytes(), _TYPES[p.suffix])
    try:
        bundle = viewer.bundle_path()
        files[bundle.name] = (bundle.read_bytes(), _TYPES[".js"])
    except FileNotFoundError as e:
        log.error("%s", e)
    return files


class ReviewApp:
    """The routes over one database and one dataset."""

    def __init__(self, db: ReviewDB, source: Source, config: AppConfig | None = None):
        self.db = db
        self.source = source
        self.config = config or AppConfig()
        self.static = _load_static()
        self._lock = threading.Lock()
        self._clips = ShardReader(source.clips, "clips")
        self._assets = ShardReader(source.assets, "assets") if source.assets is not None else None
        self._glb: OrderedDict[int, bytes] = OrderedDict()
        self.previews = previews.PreviewMaker(
            layout.previews_dir(source.review_dir), renders=layout.renders_dir(source.dataset)
        )
        routes = [
            Route("/", self.page, methods=["GET"]),
            Route("/login", self.login_page, methods=["GET"]),
            Route("/static/{name:str}", self.static_file, methods=["GET"]),
            Route("/api/login", self.login, methods=["POST"]),
            Route("/api/logout", self.logout, methods=["POST"]),
            Route("/api/next", self.next_clip, methods=["POST"]),
            Route("/api/decide", self.decide, methods=["POST"]),
            Route("/api/undo", self.undo, methods=["POST"]),
            Route("/api/progress", self.progress, methods=["GET"]),
            Route("/api/clips/{num:int}/model.glb", self.model, methods=["GET"]),
            Route("/api/clips/{num:int}/preview/{kind:str}", self.preview, methods=["GET"]),
        ]
        self.asgi = Starlette(
            routes=routes,
            middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=list(self.config.allowed_hosts))],
        )

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            body = await _read_capped(scope, receive)
            if body is None:
                await _too_large(send)
                return
            receive = _replay(body, receive)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                for k, v in _HEADERS.items():
                    if k.lower().encode() not in present:
                        headers.append((k.lower().encode(), v.encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.asgi(scope, receive, send_with_headers)

    # -- helpers ------------------------------------------------------------------------------------------
    def _session(self, request: Request) -> tuple[str, str] | None:
        return self.db.session(request.cookies.get(COOKIE))

    def _cookie(self, response: Response, name: str, value: str, max_age: int | None = None) -> None:
        response.set_cookie(
            name, value, max_age=max_age, httponly=True, samesite="strict", secure=self.config.secure_cookies, path="/"
        )

    @staticmethod
    def _same_origin(request: Request) -> bool:
        origin = request.headers.get("origin")
        if origin is None:  # not a browser, or a browser that sends no Origin on same-origin requests
            return True
        host = request.headers.get("host", "")
        return origin in (f"http://{host}", f"https://{host}")

    async def _state_change(self, request: Request) -> tuple[str, dict[str, Any]] | Response:
        """(reviewer, JSON body) of an authorised POST, or the error response."""
        if not self._same_origin(request):
            return _error(403, "cross-origin request refused")
        sess = self._session(request)
        if sess is None:
            return _error(401, "not signed in")
        reviewer, csrf = sess
        sent = request.headers.get("x-csrf-token", "")
        if not hmac.compare_digest(sent.encode(), csrf.encode()):
            return _error(403, "missing or wrong CSRF token")
        body = await _json_body(request)
        if body is None:
            return _error(400, "expected a JSON object")
        return reviewer, body

    def _clip_payload(self, num: int, clip_id: str) -> dict[str, Any]:
        with self._lock:
            row = self._clips.get(clip_id)
        meta = json.loads(row.get("meta_json") or "{}")
        names = [str(n) for n in row["joint_names"]]
        has_mesh = False
        if self._assets is not None:
            with self._lock:
                try:
                    arow = self._assets.get(row["asset_id"])
                    has_mesh = int(arow["num_vertices"]) > 0 and (
                        int(arow["num_joints"]) == int(row["num_joints"]) or "source_joints" in meta
                    )
                except KeyError:
                    pass
        return {
            "num": num,
            "clip_id": clip_id,
            "clip_name": row["clip_name"],
            "asset_id": row["asset_id"],
            "joints": int(row["num_joints"]),
            "joint_names": names[:256],
            "frames": int(row["num_frames"]),
            "fps": float(row["fps"]),
            "category": row.get("category"),
            "split": row.get("split"),
            "source": row["source_path"],
            "source_format": row["source_format"],
            "licence": row.get("licence"),
            "vlm": vlm_of(meta),
            "needs_review": bool(meta.get("needs_review")),
            "mesh": has_mesh,
            "model_url": f"/api/clips/{num}/model.glb",
            "previews": {k: f"/api/clips/{num}/preview/{k}" for k in previews.KINDS},
        }

    def _clip_and_asset(self, clip_id: str):
        with self._lock:
            clip = self._clips.clip(clip_id)
            asset = None
            if self._assets is not None:
                try:
                    asset = self._assets.asset(clip.asset_id)
                except KeyError:
                    asset = None
        return clip, asset

    # -- pages and files ----------------------------------------------------------------------------------
    def _html(self, name: str, **values: str) -> str:
        text = self.static[name][0].decode("utf-8")
        for k, v in values.items():
            text = text.replace("{{" + k + "}}", _escape(v))
        return text

    def page(self, request: Request) -> Response:
        sess = self._session(request)
        if sess is None:
            return RedirectResponse("/login", status_code=303)
        reviewer, csrf = sess
        reasons = json.dumps(list(self.config.reasons))
        return Response(
            self._html("review.html", csrf=csrf, reviewer=reviewer, reasons=reasons), media_type="text/html"
        )

    def login_page(self, request: Request) -> Response:
        token = secrets.token_urlsafe(24)
        html = self._html("login.html", csrf=token, mode=self.config.auth.mode)
        resp = Response(html, media_type="text/html")
        self._cookie(resp, LOGIN_COOKIE, token, max_age=3600)
        return resp

    def static_file(self, request: Request) -> Response:
        entry = self.static.get(request.path_params["name"])
        if entry is None or entry[1] == "text/html":
            return _error(404, "no such file")
        return Response(entry[0], media_type=entry[1], headers={"Cache-Control": "no-cache"})

    # -- API ------------------------------------------------------------------------------------------------
    async def login(self, request: Request) -> Response:
        if not self._same_origin(request):
            return _error(403, "cross-origin request refused")
        body = await _json_body(request)
        cookie = request.cookies.get(LOGIN_COOKIE, "")
        if body is None or not cookie or not hmac.compare_digest(str(body.get("csrf", "")).encode(), cookie.encode()):
            return _error(403, "sign-in form expired: reload the page")
        name = body.get("name")
        if not valid_name(name):
            return _error(400, "a name is 1 to 40 letters, digits, spaces or ._@-")
        if not self.config.auth.check(name, body.get("secret")):
            self.db.audit(name, "sign_in_refused")
            return _error(403, "wrong token or password")
        token, _ = self.db.new_session(name)
        resp = JSONResponse({"ok": True, "reviewer": name})
        self._cookie(resp, COOKIE, token, max_age=30 * 24 * 3600)
        resp.delete_cookie(LOGIN_COOKIE, path="/")
        return resp

    async def logout(self, request: Request) -> Response:
        got = await self._state_change(request)
        if isinstance(got, Response):
            return got
        self.db.end_session(request.cookies.get(COOKIE, ""))
        resp = JSONResponse({"ok": True})
        resp.delete_cookie(COOKIE, path="/")
        return resp

    async def next_clip(self, request: Request) -> Response:
        got = await self._state_change(request)
        if isinstance(got, Response):
            return got
        reviewer, _ = got
        lease = self.db.next_clip(reviewer)
        progress = self.db.progress(reviewer)
        if lease is None:
            return JSONResponse({"clip": None, "progress": progress})
        return JSONResponse(
            {
                "clip": self._clip_payload(lease.num, lease.clip_id),
                "lease_expires": lease.expires,
                "progress": progress,
            }
        )

    async def decide(self, request: Request) -> Response:
        got = await self._state_change(request)
        if isinstance(got, Response):
            return got
        reviewer, body = got
        num, verdict = body.get("num"), body.get("verdict")
        if not _valid_num(num) or self.db.clip_id(num) is None:
            return _error(400, "unknown clip number")
        if verdict not in ("accept", "reject", "skip"):
            return _error(400, "verdict is accept, reject or skip")
        reason, note = body.get("reason"), body.get("note") or ""
        if not isinstance(note, str) or len(note) > 2000:
            return _error(400, "a note is text of at most 2000 characters")
        if verdict == "reject":
            if reason not in self.config.reasons:
                return _error(400, f"reason must be one of {list(self.config.reasons)}")
            if reason == "other" and not note.strip():
                return _error(400, "rejecting as 'other' needs a note")
        else:
            reason = None
        action_id = body.get("action_id")
        if action_id is not None and not (isinstance(action_id, str) and _ACTION_RE.fullmatch(action_id)):
            return _error(400, "bad action_id")
        try:
            row = self.db.decide(reviewer, num, verdict, reason, note.strip() or None, action_id, require_lease=True)
        except LeaseLost as e:
            return _error(409, str(e))
        return JSONResponse(
            {"saved": True, "decision": row["id"], "verdict": row["verdict"], "progress": self.db.progress(reviewer)}
        )

    async def undo(self, request: Request) -> Response:
        got = await self._state_change(request)
        if isinstance(got, Response):
            return got
        reviewer, _ = got
        try:
            out = self.db.undo(reviewer)
        except NothingToUndo:
            return _error(409, "nothing to undo")
        return JSONResponse({**out, "progress": self.db.progress(reviewer)})

    def progress(self, request: Request) -> Response:
        sess = self._session(request)
        if sess is None:
            return _error(401, "not signed in")
        return JSONResponse(self.db.progress(sess[0]))

    def model(self, request: Request) -> Response:
        if self._session(request) is None:
            return _error(401, "not signed in")
        num = int(request.path_params["num"])
        clip_id = self.db.clip_id(num) if _valid_num(num) else None
        if clip_id is None:
            return _error(404, "unknown clip number")
        with self._lock:
            data = self._glb.get(num)
            if data is not None:
                self._glb.move_to_end(num)
        if data is None:
            clip, asset = self._clip_and_asset(clip_id)
            data = viewer.clip_glb(clip, asset)
            with self._lock:
                self._glb[num] = data
                while len(self._glb) > self.config.glb_cache:
                    self._glb.popitem(last=False)
        return Response(data, media_type="model/gltf-binary")

    def preview(self, request: Request) -> Response:
        if self._session(request) is None:
            return _error(401, "not signed in")
        num, kind = int(request.path_params["num"]), request.path_params["kind"]
        clip_id = self.db.clip_id(num) if _valid_num(num) else None
        if clip_id is None or kind not in previews.KINDS:
            return _error(404, "no such preview")
        try:
            data = self.previews.get(num, kind, lambda: self._clip_and_asset(clip_id), clip_id)
        except previews.PreviewUnavailable as e:
            return _error(404, str(e))
        return Response(data, media_type=previews.KINDS[kind])


def _escape(text: str) -> str:
    return (
        str(text)
        .replace("&", "&amp;")
        .replace("<", "&lt;")
        .replace(">", "&gt;")
        .replace('"', "&quot;")
        .replace("'", "&#39;")
    )


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def _valid_num(num: object) -> bool:
    return isinstance(num, int) and not isinstance(num, bool) and 0 <= num <= _MAX_NUM


async def _read_capped(scope, receive) -> list[dict] | None:
    """The request body's messages, at most :data:`MAX_BODY` bytes in all; None when it is longer.

    A declared ``Content-Length`` over the cap is refused before a byte of the body is read; a body without
    one (chunked) is read only up to the cap, so no request costs more memory than that, signed in or not.
    """
    for k, v in scope.get("headers", []):
        if k.lower() == b"content-length":
            if not v.strip().isdigit() or int(v) > MAX_BODY:
                return None
    messages: list[dict] = []
    total = 0
    while True:
        message = await receive()
        messages.append(message)
        if message["type"] != "http.request":
            return messages
        total += len(message.get("body", b""))
        if total > MAX_BODY:
            return None
        if not message.get("more_body", False):
            return messages


def _replay(messages: list[dict], receive):
    pending = list(messages)

    async def replayed():
        if pending:
            return pending.pop(0)
        return await receive()

    return replayed


async def _too_large(send) -> None:
    body = json.dumps({"error": f"request body over {MAX_BODY} bytes refused"}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        (b"connection", b"close"),
    ]
    headers += [(k.lower().encode(), v.encode()) for k, v in _HEADERS.items()]
    await send({"type": "http.response.start", "status": 413, "headers": headers})
    await send({"type": "http.response.body", "body": body})


async def _json_body(request: Request) -> dict[str, Any] | None:
    raw = await request.body()
    if len(raw) > MAX_BODY:
        return None
    if not raw:
        return {}
    try:
        body = json.loads(raw)
    except ValueError:
        return None
    return body if isinstance(body, dict) else None

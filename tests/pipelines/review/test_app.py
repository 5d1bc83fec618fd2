"""The review app's HTTP surface: sign-in, CSRF, origin checks, clip numbers, static files, headers, previews."""

from __future__ import annotations

import importlib.util
import re

import pytest

pytest.importorskip("starlette", reason="needs the review extra (pip install 'mobjaverse[review]')")
pytest.importorskip("httpx", reason="the Starlette test client needs httpx")

from starlette.testclient import TestClient  # noqa: E402

from mobjaverse_pipelines.review.app import AppConfig, ReviewApp  # noqa: E402
from mobjaverse_pipelines.review.auth import Auth, hash_password, load_passwords  # noqa: E402
from mobjaverse_pipelines.review.db import ReviewDB  # noqa: E402
from mobjaverse_pipelines.review.queue import build_queue, resolve_source  # noqa: E402


def _app(dataset, auth: Auth | None = None) -> ReviewApp:
    source = resolve_source(dataset)
    db = ReviewDB(source.review_dir / "review.sqlite")
    db.sync_clips(build_queue(source))
    return ReviewApp(db, source, AppConfig(auth=auth or Auth()))


def _sign_in(client: TestClient, name: str, secret: str | None = None):
    page = client.get("/login")
    csrf = re.search(r'name="login-csrf" content="([^"]+)"', page.text).group(1)
    return client.post("/api/login", json={"name": name, "secret": secret, "csrf": csrf})


def _csrf(client: TestClient) -> str:
    return re.search(r'name="csrf-token" content="([^"]+)"', client.get("/").text).group(1)


@pytest.fixture
def client(dataset):
    with TestClient(_app(dataset), base_url="http://127.0.0.1") as c:
        yield c


def test_sign_in_review_and_model(client):
    assert client.get("/", follow_redirects=False).status_code == 303
    assert _sign_in(client, "alice").json()["ok"]
    h = {"X-CSRF-Token": _csrf(client)}
    clip = client.post("/api/next", headers=h, json={}).json()["clip"]
    assert clip["joints"] == 10 and clip["frames"] == 40 and clip["mesh"]
    glb = client.get(clip["model_url"])
    assert glb.status_code == 200 and glb.content[:4] == b"glTF"
    saved = client.post(
        "/api/decide", headers=h, json={"num": clip["num"], "verdict": "accept", "action_id": "abcdef0123456789"}
    )
    assert saved.status_code == 200 and saved.json()["saved"]
    assert client.post("/api/undo", headers=h, json={}).json()["clip_id"] == clip["clip_id"]


def test_every_state_change_needs_the_csrf_token(client):
    _sign_in(client, "alice")
    for path in ("/api/next", "/api/decide", "/api/undo", "/api/logout"):
        assert client.post(path, json={}).status_code == 403, path
        assert client.post(path, json={}, headers={"X-CSRF-Token": "wrong"}).status_code == 403, path
    h = {"X-CSRF-Token": _csrf(client), "Origin": "http://evil.example"}
    assert client.post("/api/next", headers=h, json={}).status_code == 403


def test_other_host_names_are_refused(client):
    # DNS rebinding: a page of evil.example resolving to 127.0.0.1 is same-origin with itself, not with the app
    assert client.get("/login", headers={"Host": "evil.example:8765"}).status_code == 400
    assert (
        client.post(
            "/api/login", headers={"Host": "evil.example", "Origin": "http://evil.example"}, json={}
        ).status_code
        == 400
    )
    assert client.get("/login", headers={"Host": "localhost:8765"}).status_code == 200


def test_sign_in_needs_the_form_token(client):
    client.get("/login")
    assert client.post("/api/login", json={"name": "alice", "csrf": "forged"}).status_code == 403
    assert _sign_in(client, "../../etc").status_code == 400


def test_clip_numbers_are_validated(client):
    _sign_in(client, "alice")
    h = {"X-CSRF-Token": _csrf(client)}
    for num in (10**6, -1, "1", True, None):
        assert client.post("/api/decide", headers=h, json={"num": num, "verdict": "accept"}).status_code == 400
    assert client.get("/api/clips/999999/model.glb").status_code == 404
    assert client.get("/api/clips/0/preview/..%2F..%2Freview.sqlite").status_code == 404
    n = client.post("/api/next", headers=h, json={}).json()["clip"]["num"]
    bad = client.post("/api/decide", headers=h, json={"num": n, "verdict": "reject", "reason": "nope"})
    assert bad.status_code == 400
    other = client.post("/api/decide", headers=h, json={"num": n, "verdict": "reject", "reason": "other"})
    assert other.status_code == 400  # 'other' needs a note


def test_static_files_come_from_the_package_only(client):
    assert client.get("/static/review.js").status_code == 200
    assert client.get("/static/player.js").headers["content-type"].startswith("text/javascript")
    for bad in (
        "/static/..%2Fapp.py",
        "/static/%2E%2E/db.py",
        "/static/review.html",
        "/static/app.py",
        "/static/../../pyproject.toml",
    ):
        assert client.get(bad).status_code == 404, bad


def test_security_headers(client):
    r = client.get("/login")
    assert "script-src 'self'" in r.headers["content-security-policy"]
    assert r.headers["x-frame-options"] == "DENY"
    cookie = r.headers["set-cookie"].lower()
    assert "httponly" in cookie and "samesite=strict" in cookie


def test_model_and_progress_need_a_session(client):
    assert client.get("/api/clips/1/model.glb").status_code == 401
    assert client.get("/api/progress").status_code == 401


def test_other_addresses_need_a_token_or_passwords(dataset, tmp_path):
    with pytest.raises(ValueError, match="token"):
        Auth.make().check_bind("0.0.0.0")
    Auth.make().check_bind("127.0.0.1")
    Auth.make(token="t" * 24).check_bind("0.0.0.0")
    with TestClient(_app(dataset, Auth.make(token="s3cret-s3cret-s3cret")), base_url="http://127.0.0.1") as c:
        assert _sign_in(c, "alice", "wrong").status_code == 403
        assert _sign_in(c, "alice", "s3cret-s3cret-s3cret").status_code == 200
    pw = tmp_path / "passwords"
    pw.write_text(f"alice:{hash_password('correct horse')}\n")
    with TestClient(_app(dataset, Auth.make(passwords=pw)), base_url="http://127.0.0.1") as c:
        assert _sign_in(c, "bob", "correct horse").status_code == 403
        assert _sign_in(c, "alice", "correct horse").status_code == 200
    pw.write_text("alice:plain\n")
    with pytest.raises(ValueError, match="passwords:1"):
        load_passwords(pw)


def test_previews_are_made_on_demand(client, dataset):
    if importlib.util.find_spec("pyrender") is None:  # not imported here: the backend picks the GL platform first
        pytest.skip("previews need the render extra")
    _sign_in(client, "alice")
    clip = client.post("/api/next", headers={"X-CSRF-Token": _csrf(client)}, json={}).json()["clip"]
    r = client.get(clip["previews"]["sheet.png"])
    if r.status_code == 404 and "renderer" in r.json().get("error", ""):
        pytest.skip(f"renderer unavailable here: {r.json()['error']}")
    assert r.status_code == 200 and r.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert (dataset / "review" / "previews" / f"{clip['num']}.sheet.png").is_file()
    gif = client.get(clip["previews"]["gif"])
    assert gif.status_code == 200 and gif.content[:4] == b"GIF8"


def test_previews_of_the_render_stage_are_served(client, dataset):
    from mobjaverse.render.output import clip_folder

    _sign_in(client, "alice")
    clip = client.post("/api/next", headers={"X-CSRF-Token": _csrf(client)}, json={}).json()["clip"]
    folder = dataset / "renders" / clip_folder(clip["clip_id"])
    folder.mkdir(parents=True)
    (folder / "contact_sheet.png").write_bytes(b"\x89PNG\r\n\x1a\nmade by the render stage")
    r = client.get(clip["previews"]["sheet.png"])
    assert r.status_code == 200 and r.content.endswith(b"made by the render stage")
    assert not (dataset / "review" / "previews" / f"{clip['num']}.sheet.png").exists()
    (folder / "render.json").write_text("{}")  # the render stage finished this clip without an MP4
    mp4 = client.get(clip["previews"]["mp4"])
    assert mp4.status_code == 404 and "render stage made no mp4" in mp4.json()["error"]
    assert not (dataset / "review" / "previews" / f"{clip['num']}.mp4").exists()  # not rendered again

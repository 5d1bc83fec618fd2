"""The dataset browser in headless Chromium: from disk (file://) and from a static server on 127.0.0.1."""

from __future__ import annotations

import functools
import http.server
import io
import threading

import numpy as np
import pytest

from mobjaverse.browse import build_site

from .conftest import HOSTILE_NAME, PLAN

BACKGROUND = np.array([0x20, 0x24, 0x2B])  # the player's clear colour


def _page(browser, url: str):
    ctx = browser.new_context(viewport={"width": 1280, "height": 860})
    page = ctx.new_page()
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.on("console", lambda m: page.errors.append(m.text) if m.type == "error" else None)
    page.goto(url)
    return page


def _canvas(page) -> np.ndarray:
    from PIL import Image

    png = page.locator("[data-testid=player-canvas]").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _assert_plays(page) -> None:
    """The player loaded the clip, plays it (the frame advances) and draws it (pixels change from frame to frame)."""
    page.wait_for_selector("body[data-player]:not([data-player=loading])", state="attached", timeout=30000)
    assert page.get_attribute("body", "data-player") == "ready", page.locator("main").inner_text()[:500]
    canvas = "[data-testid=player-canvas]"
    f0 = page.get_attribute(canvas, "data-frame")
    page.wait_for_selector(f"{canvas}:not([data-frame='{f0}'])", state="attached", timeout=20000)
    # two animation frames six apart, paused so that a slow machine cannot alias them to the same pose
    page.keyboard.press("Space")
    assert page.get_attribute(canvas, "data-playing") == "0"
    page.wait_for_timeout(200)
    a = _canvas(page)
    for _ in range(6):
        page.keyboard.press("ArrowRight")
    page.wait_for_timeout(200)
    b = _canvas(page)
    page.keyboard.press("Space")
    not_bg = (np.abs(a - BACKGROUND).max(-1) > 24).mean()
    changed = (np.abs(a - b).max(-1) > 24).sum()
    assert not_bg > 0.005, f"the canvas is background only ({not_bg:.4f} of pixels differ)"
    assert changed > 20, "the 3D view does not change between two frames of the animation"


def _follow(page, link) -> None:
    """Click a link and wait until the page it opens has loaded (a click does not wait for the new document, so
    a query right after it may run on a page not yet parsed)."""
    with page.expect_navigation():
        link.click()


def test_from_disk_filter_clip_page_player(browser, browse_dataset, tmp_path, output_dir):
    root, ids = browse_dataset
    site = tmp_path / "site"
    build_site(root, site)
    page = _page(browser, (site / "index.html").as_uri())
    rows = page.locator("#clips tbody tr")
    assert rows.count() == len(PLAN)
    assert page.get_attribute("body", "data-shown") == str(len(PLAN))
    # the hostile clip name is text: no script ran, no element was injected
    assert page.locator("a.clip").first.text_content() == HOSTILE_NAME
    assert page.locator("img[src=x]").count() == 0
    assert page.locator("script").count() == 1  # browse.js only
    assert page.locator("#clips img").count() == 3  # the three clips with a contact sheet have a thumbnail
    page.screenshot(path=str(output_dir / "01_index.png"), full_page=True)

    page.fill("#jmin", "10")
    page.fill("#jmax", "20")
    assert page.get_attribute("body", "data-shown") == str(sum(10 <= j <= 20 for j, _, _ in PLAN))
    page.select_option("#category", "quadruped")
    assert page.get_attribute("body", "data-shown") == "1"  # 20 joints; the 30-joint quadruped is out of range
    visible = page.locator("#clips tbody tr:not([hidden]) a.clip")
    assert visible.count() == 1 and visible.text_content() == "walk 2"
    assert "category=quadruped" in page.url
    page.screenshot(path=str(output_dir / "02_index_filtered.png"), full_page=True)
    page.click("#reset")
    page.wait_for_selector(f"body[data-shown='{len(PLAN)}']", state="attached")

    # the split and category pages list their clips
    _follow(page, page.locator("header.nav a:has-text('val_seen')"))
    assert page.locator("#clips tbody tr").count() == 1
    _follow(page, page.locator("header.nav a:has-text('biped')"))
    assert page.locator("#clips tbody tr").count() == 2

    # a clip page: metadata, decisions (escaped), the player drawing and animating the clip's GLB
    _follow(page, page.locator("a.clip", has_text="walk 1"))
    assert page.locator("[data-testid=clip-name]").text_content() == "walk 1"
    assert page.locator("table.decisions tbody tr").count() == 1
    assert "scaled to a unit box <b>bold</b>" in page.locator("table.decisions").inner_text()
    assert "home" not in page.locator("dl.meta").inner_text()  # absolute source paths become file names
    _assert_plays(page)
    page.screenshot(path=str(output_dir / "03_clip_from_disk.png"), full_page=True)

    # the hostile clip's own page shows its name as text too
    page.goto((site / "index.html").as_uri())
    _follow(page, page.locator("a.clip").first)
    assert page.locator("[data-testid=clip-name]").text_content() == HOSTILE_NAME
    assert page.title() == HOSTILE_NAME
    assert page.locator("img[src=x]").count() == 0
    _assert_plays(page)
    page.screenshot(path=str(output_dir / "04_hostile_clip.png"), full_page=True)
    assert page.errors == [], page.errors


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture
def static_server(tmp_path):
    """Python's static file server on 127.0.0.1 (an ephemeral port), serving ``tmp_path/site``."""
    handler = functools.partial(_Quiet, directory=str(tmp_path / "site"))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()
    t.join(10)


def test_served_by_a_static_server(browser, browse_dataset, tmp_path, static_server, output_dir):
    root, ids = browse_dataset
    build_site(root, tmp_path / "site", limit=3)
    page = _page(browser, static_server + "/index.html")
    assert page.locator("#clips tbody tr").count() == 3
    _follow(page, page.locator("a.clip", has_text="walk 2"))
    _assert_plays(page)  # fetched the .glb over HTTP this time
    page.keyboard.press("Space")
    assert page.get_attribute("[data-testid=player-canvas]", "data-playing") == "0"
    page.screenshot(path=str(output_dir / "05_clip_served.png"), full_page=True)
    assert page.errors == [], page.errors


def test_curated_folder_with_renders(browser, curated_small, tmp_path, output_dir):
    """The default pipeline's output: the render stage's contact sheets as thumbnails, skinned meshes played."""
    site = tmp_path / "site"
    res = build_site(curated_small, site, limit=8)
    assert res.with_previews == res.clips == 8
    page = _page(browser, (site / "index.html").as_uri())
    assert page.locator("#clips tbody tr").count() == 8
    assert page.locator("#clips img").count() == 8
    page.locator("#clips img").last.scroll_into_view_if_needed()  # thumbnails load lazily
    page.wait_for_function("() => [...document.querySelectorAll('#clips img')].every(i => i.complete)")
    assert all(w > 0 for w in page.eval_on_selector_all("#clips img", "els => els.map(e => e.naturalWidth)"))
    # each thumbnail is one view at one frame, shown large enough to tell a dog from a man (not a squeezed strip)
    shown = page.eval_on_selector_all("#clips img", "els => els.map(e => [e.clientWidth, e.clientHeight])")
    assert all(w >= 150 and h >= 150 for w, h in shown), shown
    import numpy as np
    from PIL import Image

    for p in sorted(site.glob("clips/*.thumb.png")):
        im = np.asarray(Image.open(p).convert("RGB")).astype(int)
        assert im.shape[:2] == (160, 160), p
        ys, xs = np.nonzero(np.abs(im - 255).sum(-1) > 60)
        span = max(np.ptp(ys), np.ptp(xs)) + 1 if len(ys) else 0
        assert span >= 0.4 * 160, (p.name, span)  # the figure is large in the poster
    page.evaluate("() => window.scrollTo(0, 0)")
    page.screenshot(path=str(output_dir / "06_curated_index.png"), full_page=True)
    _follow(page, page.locator("a.clip").first)
    _assert_plays(page)
    assert page.locator(".media img.sheet").count() == 1
    page.screenshot(path=str(output_dir / "07_curated_clip.png"), full_page=True)
    assert page.errors == [], page.errors

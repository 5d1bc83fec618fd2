"""The dataset browser draws a textured asset with its texture: pixels of the Fox's fur on the clip page's canvas."""

from __future__ import annotations

import functools
import http.server
import threading

import numpy as np

from mobjaverse.cli import main
from tests.browser_helpers import fur_pixels, watch_network

from .test_browser import BACKGROUND, _canvas


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def test_clip_page_draws_the_fox_with_its_fur(browser, tmp_path, output_dir):
    from tests.conftest import asset

    fox = asset("gltf/Fox.glb")
    assert main(["ingest", str(fox), "--out", str(tmp_path / "fox"), "--workers", "1", "-q"]) == 0
    assert main(["browse", str(tmp_path / "fox"), "--out", str(tmp_path / "site"), "--limit", "1", "-q"]) == 0
    handler = functools.partial(_Quiet, directory=str(tmp_path / "site"))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    t.start()
    try:
        page = browser.new_context(viewport={"width": 1280, "height": 860}).new_page()
        seen = watch_network(page)
        page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/index.html")
        with page.expect_navigation():
            page.locator("a.clip").first.click()
        page.wait_for_selector("body[data-player]:not([data-player=loading])", state="attached", timeout=30000)
        assert page.get_attribute("body", "data-player") == "ready"
        page.wait_for_timeout(1500)  # the texture decodes after the mesh is first drawn
        image = _canvas(page)
        page.screenshot(path=str(output_dir / "08_fox_textured.png"), full_page=True)
        drawn = (np.abs(image - BACKGROUND).max(-1) > 24).mean()
        fur = fur_pixels(image)
        assert drawn > 0.01, f"the Fox covers {drawn:.4f} of the canvas"
        assert fur > 0.3 * drawn, f"only {fur:.4f} of the canvas has the fur's colours ({drawn:.4f} drawn)"
        assert seen == {"console_errors": [], "failed_requests": []}, seen
    finally:
        httpd.shutdown()
        httpd.server_close()
        t.join(10)

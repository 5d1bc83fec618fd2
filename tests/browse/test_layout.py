"""The browse site's clip pages at a laptop's width (1280 px) in headless Chromium: nothing is cut off at the right
edge; a table wider than its place scrolls inside its own box, never the page."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WIDTH = 1280

MEASURE = """() => {
  const t = document.querySelector('table.decisions');
  const box = t.closest('.table-scroll');
  const r = t.getBoundingClientRect(), b = box ? box.getBoundingClientRect() : null;
  return {table_right: r.right, box_right: b ? b.right : null,
          box_scrolls: box ? box.scrollWidth > box.clientWidth : false,
          box_overflow: box ? getComputedStyle(box).overflowX : null,
          page_width: document.documentElement.scrollWidth, view: document.documentElement.clientWidth};
}"""


def test_decisions_table_fits_a_1280px_window(browser, curated_small, tmp_path, output_dir):
    site = tmp_path / "site"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run(
        [sys.executable, "-m", "mobjaverse.cli", "browse", str(curated_small), "--out", str(site), "--no-3d", "-q"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    pages = sorted((site / "clips").glob("*.html"))
    assert pages
    ctx = browser.new_context(viewport={"width": WIDTH, "height": 860})
    page = ctx.new_page()
    widest = None
    for f in pages:
        page.goto(f.as_uri())
        if page.locator("table.decisions").count() == 0:
            continue
        m = page.evaluate(MEASURE)
        assert m["page_width"] <= m["view"], (f.name, m)  # the page itself never scrolls sideways
        if m["table_right"] > m["view"] + 0.5:  # wider than the window: it must scroll inside its own box
            assert m["box_right"] is not None and m["box_right"] <= m["view"] + 0.5, (f.name, m)
            assert m["box_scrolls"] and m["box_overflow"] in ("auto", "scroll"), (f.name, m)
        if widest is None or m["table_right"] > widest[1]["table_right"]:
            widest = (f, m)
    assert widest is not None, "no clip page has a decisions table"
    page.goto(widest[0].as_uri())
    page.screenshot(path=str(output_dir / "08_clip_decisions_1280.png"), full_page=True)
    ctx.close()

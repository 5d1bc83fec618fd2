"""The dataset browser's files: escaping, no machine paths, --no-3d, rebuilds, refusals, a real curated folder."""

from __future__ import annotations

import html
import importlib.util
import re

import pytest

from mobjaverse.browse import build_site, resolve
from mobjaverse.cli import main
from mobjaverse.shards import ShardReader

from .conftest import HOSTILE_NAME, PLAN


def _texts(site):
    return {p: p.read_bytes() for p in site.rglob("*") if p.is_file()}


def test_escaped_and_no_machine_paths(browse_dataset, tmp_path):
    root, ids = browse_dataset
    site = tmp_path / "site"
    res = build_site(root, site)
    assert (res.clips, res.with_3d, res.with_previews, res.failed) == (len(PLAN), len(PLAN), 3, {})
    files = _texts(site)
    pages = {p: b.decode() for p, b in files.items() if p.suffix == ".html"}
    assert len(pages) == 1 + 3 + 3 + len(PLAN)  # index, 3 splits, 3 categories, one per clip
    for p, text in pages.items():
        assert HOSTILE_NAME not in text and "<script>window" not in text, p
        assert "<b>bold</b>" not in text, p
        assert re.findall(r"<script(?! src=\"(?:\.\./)?static/(?:player|browse)\.js\">)", text) == [], p
    assert html.escape(HOSTILE_NAME, quote=True) in pages[site / "index.html"]
    for p, data in files.items():  # nothing of the machine: neither the dataset's folder nor the source paths
        assert str(tmp_path).encode() not in data and b"/home/someone" not in data, p
    assert len(list(site.glob("clips/*.glb"))) == len(PLAN) == len(list(site.glob("clips/*.glb.js")))
    assert len(list(site.glob("clips/*.thumb.png"))) == 3
    # file names come from the slug, never from the clip name
    assert all(re.fullmatch(r"[A-Za-z0-9_.-]+", p.name) for p in files)


def test_decisions_on_their_clip_page_only(browse_dataset, tmp_path):
    root, ids = browse_dataset
    site = tmp_path / "site"
    build_site(root, site)
    with_rows = [p for p in site.glob("clips/*.html") if '<table class="decisions">' in p.read_text()]
    assert len(with_rows) == 1 and "scaled to a unit box &lt;b&gt;bold&lt;/b&gt;" in with_rows[0].read_text()
    assert "walk 1" in with_rows[0].read_text()


def test_no_3d_and_limit(browse_dataset, tmp_path):
    root, ids = browse_dataset
    site = tmp_path / "site"
    res = build_site(root, site, limit=2, three_d=False)
    assert res.clips == 2 and res.with_3d == 0
    assert not list(site.rglob("*.glb")) and not (site / "static" / "player.js").exists()
    page = next(site.glob("clips/*.html")).read_text()
    assert 'id="player"' not in page and "player.js" not in page and "--no-3d" in page


def test_rebuild_replaces_and_foreign_folder_refused(browse_dataset, tmp_path):
    root, ids = browse_dataset
    site = tmp_path / "site"
    build_site(root, site)
    build_site(root, site, limit=2)
    assert len(list(site.glob("clips/*.html"))) == 2  # no page of a clip no longer listed lingers
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not a dataset browser site"):
        build_site(root, mine)
    assert (mine / "notes.txt").read_text() == "keep me" and len(list(mine.iterdir())) == 1


def test_export_failure_costs_only_the_3d_view(browse_dataset, tmp_path):
    root, ids = browse_dataset
    res = build_site(root, tmp_path / "site", max_glb_mb=1e-6)
    assert set(res.failed) == set(ids) and res.with_3d == 0
    page = next((tmp_path / "site").glob("clips/*.html")).read_text()
    assert "No 3D view: the export failed (ValueError)" in page


def test_cli(browse_dataset, tmp_path, capsys):
    root, ids = browse_dataset
    assert main(["browse", str(root), "--out", str(tmp_path / "site"), "--limit", "2", "-q"]) == 0
    out = capsys.readouterr().out
    assert "wrote 2 clip pages (2 with the 3D view, 2 with previews)" in out and "index.html" in out
    assert main(["browse", str(tmp_path / "nothing"), "--out", str(tmp_path / "s2")]) == 2
    err = capsys.readouterr().err
    assert "nothing" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as ex:
        main(["browse", str(root), "--out", str(tmp_path / "s3"), "--limit", "0"])
    assert ex.value.code == 2


def test_ingest_folder_without_previews(tmp_path):
    from mobjaverse.synthetic.defects import make_dataset

    make_dataset(tmp_path / "ds", num_clips=3, num_joints=8, num_frames=12, seed=2, defects=False)
    res = build_site(tmp_path / "ds", tmp_path / "site", three_d=False)
    assert res.clips == 3 and res.with_previews == 0
    assert (tmp_path / "site" / "index.html").read_text().count("no preview") == 3


def test_real_curated_folder(curated_small, tmp_path):
    """The default pipeline's output: the final clip table, its decisions, the assets of the ingest folder."""
    src = resolve(curated_small)
    assert src.assets is not None and src.decisions is not None
    res = build_site(curated_small, tmp_path / "site", limit=4)
    assert res.clips == 4 and res.with_3d == 4 and not res.failed
    final = ShardReader(src.clips, "clips")
    first = (tmp_path / "site" / "clips").glob("*.html")
    assert all(any(cid in p.read_text() for cid in final.ids) for p in first)
    for p in (tmp_path / "site").rglob("*"):
        if p.is_file():
            assert str(curated_small.parent).encode() not in p.read_bytes(), p


def test_render_makes_missing_previews(tmp_path):
    """``--render``: clips without the render stage's previews get them from mobjaverse.render, kept for reruns."""
    if importlib.util.find_spec("pyrender") is None:  # not imported here: the backend picks the GL platform first
        pytest.skip("needs the renderer (pip install 'mobjaverse[render]')")
    from .conftest import make_browse_dataset

    make_browse_dataset(tmp_path / "ds", previews=False)
    site = tmp_path / "site"
    res = build_site(tmp_path / "ds", site, limit=2, three_d=False, render=True)
    assert res.with_previews == 2 and len(list(site.glob("clips/*.thumb.png"))) == 2
    assert len(list(site.glob("clips/*.gif"))) == 2
    assert len(list((site / ".renders").glob("*/contact_sheet.png"))) == 2


def test_missing_player_bundle_says_how_to_build_it(browse_dataset, tmp_path, monkeypatch, capsys):
    import mobjaverse.viewer as viewer

    monkeypatch.setattr(viewer, "STATIC_DIR", tmp_path / "no-bundle")
    root, ids = browse_dataset
    assert main(["browse", str(root), "--out", str(tmp_path / "site")]) == 2
    err = capsys.readouterr().err
    assert "make viewer" in err and "--no-3d" in err and len(err.strip().splitlines()) == 1
    assert build_site(root, tmp_path / "site", three_d=False).clips == len(PLAN)

"""The review app in a real browser: two reviewers, keyboard review, the 3D view drawing, undo, SIGKILL, restart."""

from __future__ import annotations

import io

import numpy as np

from mobjaverse_pipelines.review.db import ReviewDB
from tests.browser_helpers import fur_pixels, watch_network

BACKGROUND = np.array([0x20, 0x24, 0x2B])
JOINT = np.array([0xFF, 0xC8, 0x57])  # the skeleton overlay's joint points


def sign_in(browser, url: str, name: str):
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url + "/")
    assert page.url.endswith("/login")
    page.fill("#name", name)
    page.keyboard.press("Enter")
    page.wait_for_selector("body[data-state=ready]", timeout=30000)
    page.errors = errors
    return page


def shown(page) -> str:
    return page.get_attribute("body", "data-clip")


def act(page, *keys: str, note: str | None = None) -> str:
    """Press the keys of one decision; wait until the page says it is saved and shows the next clip."""
    before = page.get_attribute("body", "data-last-saved") or ""
    for k in keys:
        page.keyboard.press(k)
    if note is not None:
        page.wait_for_selector("#note", state="visible")
        page.keyboard.type(note)
        page.keyboard.press("Enter")
    # attribute selectors, not wait_for_function: the page's CSP forbids evaluating strings as script
    page.wait_for_selector(
        f'body[data-last-saved]:not([data-last-saved="{before}"]):is([data-state=ready], [data-state=done])',
        state="attached",
        timeout=30000,
    )
    return page.get_attribute("body", "data-last-saved")


def canvas_image(page) -> np.ndarray:
    from PIL import Image

    png = page.locator("[data-testid=player-canvas]").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def test_two_reviewers_keyboard_undo_kill_restart(browser, dataset, server_factory, output_dir):
    server = server_factory(dataset).start()
    alice = sign_in(browser, server.url, "alice")
    bob = sign_in(browser, server.url, "bob")
    assert shown(alice) != shown(bob), "two reviewers were shown the same clip"
    alice.screenshot(path=str(output_dir / "01_alice_first_clip.png"))

    # the 3D view draws the clip and animates it: the skeleton's joints are on the canvas and the image changes
    a = canvas_image(alice)
    alice.wait_for_timeout(400)
    b = canvas_image(alice)
    not_bg = (np.abs(a - BACKGROUND).max(-1) > 24).mean()
    joints = (np.abs(b - JOINT).max(-1) < 40).sum()
    changed = (np.abs(a - b).max(-1) > 24).sum()
    assert not_bg > 0.005, f"the canvas is background only ({not_bg:.4f} of pixels differ)"
    assert joints > 5, "no joint of the skeleton overlay is drawn"
    assert changed > 20, "the 3D view does not change between two frames of the animation"
    f0 = int(alice.get_attribute("[data-testid=player-canvas]", "data-frame"))
    alice.keyboard.press("Space")  # pause, step one frame, play again
    paused = int(alice.get_attribute("[data-testid=player-canvas]", "data-frame"))
    alice.keyboard.press("ArrowRight")
    stepped = int(alice.get_attribute("[data-testid=player-canvas]", "data-frame"))
    assert alice.get_attribute("[data-testid=player-canvas]", "data-playing") == "0"
    assert stepped == (paused + 1) % 40 and (f0, paused) != (None, None)
    alice.keyboard.press("Space")

    acked: dict[int, tuple] = {}  # decision id -> (reviewer, clip, verdict, reason, note)
    seen = {"alice": [shown(alice)], "bob": [shown(bob)]}

    def decide(page, who, verdict, reason=None, keys=(), note=None):
        clip = shown(page)
        assert clip != shown(bob if page is alice else alice), "the same clip is with both reviewers"
        acked[int(act(page, *keys, note=note))] = (who, clip, verdict, reason, note)
        seen[who].append(shown(page))

    decide(alice, "alice", "accept", keys=("a",))
    decide(bob, "bob", "reject", "twisting", keys=("r", "Digit2"))
    alice.keyboard.press("r")
    alice.wait_for_selector("#reasons", state="visible")
    alice.screenshot(path=str(output_dir / "02_alice_reject_reasons.png"))
    decide(alice, "alice", "reject", "other", keys=("Digit5",), note="broken wrist in frame 12")
    decide(bob, "bob", "skip", keys=("s",))

    # undo: alice's last decision is withdrawn and its clip comes back to her
    undone_clip = acked[max(k for k, v in acked.items() if v[0] == "alice")][1]
    undone_id = max(k for k, v in acked.items() if v[0] == "alice")
    alice.keyboard.press("u")
    alice.wait_for_selector(f'body[data-state=ready][data-clip="{undone_clip}"]', state="attached", timeout=30000)
    assert "undone" in alice.inner_text("#status")
    del acked[undone_id]
    decide(alice, "alice", "reject", "tearing", keys=("r", "Digit1"))
    decide(bob, "bob", "accept", keys=("a",))
    bob.screenshot(path=str(output_dir / "03_bob_after_decisions.png"))

    # SIGKILL right after an acknowledged decision, restart on the same port, keep reviewing
    decide(alice, "alice", "accept", keys=("a",))
    server.kill()
    server.start()
    alice.reload()
    alice.wait_for_selector("body[data-state=ready]", timeout=30000)  # still signed in: sessions are stored
    decide(alice, "alice", "accept", keys=("a",))
    bob.reload()
    bob.wait_for_selector("body[data-state=ready]", timeout=30000)
    decide(bob, "bob", "reject", "static", keys=("r", "Digit4"))
    alice.screenshot(path=str(output_dir / "04_alice_after_restart.png"))
    server.kill()  # and once more, with nothing shut down cleanly

    rows = {r["id"]: r for r in ReviewDB(dataset / "review" / "review.sqlite").decisions(include_undone=True)}
    for did, (who, clip, verdict, reason, note) in acked.items():
        r = rows[did]
        assert (r["reviewer"], r["clip_id"], r["verdict"], r["reason"], r["note"]) == (
            who,
            clip,
            verdict,
            reason,
            note,
        ), did
        assert r["undone"] is None
    assert rows[undone_id]["undone"] is not None
    assert len([r for r in rows.values() if r["undone"] is None]) == len(acked)
    assert not alice.errors and not bob.errors, alice.errors + bob.errors


def open_page(browser, url: str, name: str):
    """A signed-in review page whose console errors and failed requests are watched from its first request."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 800})
    page = ctx.new_page()
    seen = watch_network(page)
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.goto(url + "/")
    page.fill("#name", name)
    page.keyboard.press("Enter")
    page.wait_for_selector("body[data-state=ready]", timeout=90000)  # a loaded machine: the first GLB export
    return page, seen


def open_previews(page) -> None:
    """Unfold the rendered previews and wait for the animation (GIF or MP4) and the contact sheet."""
    page.click("#previews summary")
    page.wait_for_selector("#preview-sheet:not([hidden])", state="visible", timeout=120000)
    page.wait_for_selector("#preview-gif:not([hidden]), #preview-video:not([hidden])", state="visible", timeout=10000)
    page.wait_for_timeout(300)


def test_real_asset_plays_with_its_mesh_and_texture(browser, tmp_path, server_factory, output_dir):
    """The Fox is drawn with its fur texture (orange), not white; no console error, no failed request."""
    from mobjaverse.ingest import ingest
    from tests.conftest import asset

    fox = asset("gltf/Fox.glb")
    ingest([fox], tmp_path / "fox", workers=1, progress=False)
    server = server_factory(tmp_path / "fox").start()
    page, seen = open_page(browser, server.url, "carol")
    assert page.inner_text("dd[data-key=view]") == "skinned mesh"
    assert page.inner_text("dd[data-key=source]").endswith("Fox.glb")
    page.wait_for_timeout(1500)  # the texture decodes after the mesh is first drawn
    a = canvas_image(page)
    page.wait_for_timeout(400)
    b = canvas_image(page)
    page.screenshot(path=str(output_dir / "05_real_fox.png"))
    drawn = (np.abs(a - BACKGROUND).max(-1) > 24).mean()
    assert drawn > 0.01, f"the Fox covers {drawn:.4f} of the canvas"
    fur = fur_pixels(a, exclude=JOINT)
    assert fur > 0.3 * drawn, f"only {fur:.4f} of the canvas has the fur's colours ({drawn:.4f} drawn): untextured"
    assert (np.abs(a - b).max(-1) > 24).sum() > 20
    open_previews(page)  # made on demand: no render stage ran on this folder
    assert not page.errors, page.errors
    assert seen == {"console_errors": [], "failed_requests": []}, seen


def test_curated_previews_load_without_a_failed_request(browser, curated_small, tmp_path, server_factory):
    """A curated folder whose render stage made GIFs: the page asks for what exists, nothing answers 404."""
    import shutil

    folder = tmp_path / "curated"
    shutil.copytree(curated_small, folder)  # the review database is written beside the dataset
    server = server_factory(folder).start()
    page, seen = open_page(browser, server.url, "dana")
    open_previews(page)
    assert page.is_visible("#preview-gif") and page.inner_text("#preview-error") == ""
    assert not page.errors, page.errors
    assert seen == {"console_errors": [], "failed_requests": []}, seen

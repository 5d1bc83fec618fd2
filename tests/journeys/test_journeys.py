"""What a new user does, end to end, through the commands, other tools and a browser (docs/testing.md).

Each test is one step of the journey in the ``plain`` (no extras) and the ``full`` environment: the README's quick
start (run by the ``journey`` fixture), the JSON summaries, the published folder read by ``datasets``, DuckDB and
Polars, every curated clip exported and checked by the Khronos validator and Blender, rendering, the browse site
and the review app in Chromium, and TopoCap at smoke size. In the plain environment a command works or answers
one line naming the extra it needs, exit 2.
"""

from __future__ import annotations

import functools
import glob
import http.server
import io
import json
import os
import shlex
import socket
import subprocess
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO
from tests.interface_helpers import validate_gltf
from tests.journeys.conftest import Journey, Step, _clean_env
from tests.journeys.corpus import BROKEN, BVH_PLAN, GLTF_PLAN, ODD_NAME, TEXTURE_RGB, solid_png
from tests.readers.blender_helpers import BLENDER

HERE = Path(__file__).parent
# the first test of each environment also builds its journey (a plain install, the quick start): minutes on a busy
# machine
pytestmark = pytest.mark.timeout(1800)
#: Pixels of the texture's colour a screenshot of a textured generated mesh must hold.
MIN_TEXTURE_PIXELS = 30


def _opt(step: Step, name: str) -> str:
    """The value of option ``name`` in a README command."""
    toks = shlex.split(step.cmd)
    return toks[toks.index(name) + 1]


def _folders(j: Journey) -> tuple[Path, Path]:
    """The ingest and curated folders the README's commands wrote."""
    ingest = j.readme_step("mobjaverse ingest")
    try:
        curate = j.readme_step("python -m mobjaverse_pipelines run")
    except AssertionError:
        curate = j.readme_step("mobjaverse curate")
    return j.work / _opt(ingest, "--out"), j.work / _opt(curate, "--output")


def _rows(folder: Path, table: str = "clips", columns: list[str] | None = None) -> list[dict]:
    import pyarrow.parquet as pq

    files = sorted(glob.glob(str(folder / table / "*.parquet")))
    assert files, f"no {table} table in {folder}"
    return [r for f in files for r in pq.read_table(f, columns=columns).to_pylist()]


def _curated_clips(j: Journey) -> list[dict]:
    _, curated = _folders(j)
    cols = ["clip_id", "clip_name", "source_path", "asset_id", "split", "num_joints", "num_frames", "fps"]
    return _rows(curated, columns=cols)


def _textured_clips(j: Journey) -> list[dict]:
    """The curated clips of the generated glTF rigs (each carries the solid :data:`TEXTURE_RGB` texture)."""
    names = {name for name, _, _ in GLTF_PLAN}
    clips = [c for c in _curated_clips(j) if Path(c["source_path"]).name in names]
    assert clips, "no generated textured rig survived curation"
    return clips


def _texture_pixels(rgb: np.ndarray) -> int:
    """Pixels of the generated texture's magenta, shaded darker or lighter, when they are most of the image's
    colourful pixels (else 0: a procedural texture put in its place has patches of every hue).

    Args:
        rgb: ``(H, W, 3)`` integer image.
    """
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    want = np.array(TEXTURE_RGB, float)
    magenta = (r > 60) & (g < 0.4 * r) & (g < 0.4 * b) & (np.abs(b - want[2] / want[0] * r) < 0.25 * r + 10)
    colourful = (rgb.max(-1) - rgb.min(-1)) > 60
    n = int(magenta.sum())
    return n if n >= 0.5 * max(int(colourful.sum()), 1) else 0


def _works_or_names_extra(j: Journey, step: Step, extra: str) -> None:
    """Plain: the command names ``extra`` in one line, exit 2. Full: it works."""
    if j.plain:
        assert step.names_extra(extra), step.describe()
    else:
        assert step.rc == 0, step.describe()


# ---------------------------------------------------------------------------------------------------------------
# the README's quick start


def test_quick_start_runs_as_written(journey):
    """Every command of the README's quick start works; in a base install the TopoCap ones name the torch extra."""
    cmds = [s.cmd for s in journey.readme]
    assert any("mobjaverse ingest" in c for c in cmds) and any("--output" in c for c in cmds), cmds
    bad = []
    for s in journey.readme:
        extra_ok = journey.plain and s.cmd.startswith(".venv/bin/topocap") and s.names_extra("torch")
        if s.rc != 0 and not extra_ok:
            bad.append(s.describe())
    assert not bad, "\n\n".join(bad)


def test_every_command_answers_help(journey):
    """``--help`` of every program and of the subcommands that packages above the library register (plugins): no
    plugin may import its extra to register."""
    top = journey.step("help", ".venv/bin/mobjaverse --help")
    assert top.rc == 0 and "usage:" in top.out, top.describe()
    subs = top.out.split("{", 1)[1].split("}", 1)[0].split(",")
    assert {"ingest", "info", "export", "browse", "curate", "review"} <= set(subs), subs
    bad = []
    for cmd in [
        ".venv/bin/mobjaverse curate --help",
        ".venv/bin/mobjaverse review --help",
        ".venv/bin/topocap --help",
        ".venv/bin/python -m mobjaverse_pipelines --help",
    ]:
        s = journey.step(cmd, cmd)
        if s.rc != 0 or "usage:" not in s.out:
            bad.append(s.describe())
    assert not bad, "\n\n".join(bad)


# ---------------------------------------------------------------------------------------------------------------
# summaries


def test_info_failures_report_agree_as_json(journey):
    data, curated = _folders(journey)
    info = journey.step("info-data", f".venv/bin/mobjaverse info {data.name} --json")
    fails = journey.step("failures-data", f".venv/bin/mobjaverse failures {data.name} --json")
    cinfo = journey.step("info-curated", f".venv/bin/mobjaverse info {curated.name} --json")
    report = journey.step("report", f".venv/bin/python -m mobjaverse_pipelines report {curated.name} --json")
    for s in (info, fails, cinfo, report):
        assert s.rc == 0, s.describe()
    info, fails, cinfo, report = (json.loads(s.out) for s in (info, fails, cinfo, report))

    # every generated file became a clip; every other file a clip or one failure row with a reason
    sources = {Path(r["source_path"]).name for r in _rows(data, columns=["source_path"])}
    assert {n for n, _, _ in GLTF_PLAN + BVH_PLAN} <= sources
    assert info["clips"] >= len(GLTF_PLAN) + len(BVH_PLAN)
    assert sum(info["failures"].values()) == len(fails)
    assert all(f["reason"] and f["message"] and f["source_path"] for f in fails), fails
    failed = {Path(f["source_path"]).name: f["reason"] for f in fails}
    assert BROKEN in failed and BROKEN not in sources, failed
    # the file whose name is not UTF-8 is a clip or one failure row, under a name that shows where it is
    stem = ODD_NAME.split("caf")[0] + "caf"
    assert any(stem in n for n in [*sources, *failed]), (sources, failed)
    text = journey.readme_step("mobjaverse failures")
    assert len([line for line in text.out.splitlines() if line.strip()]) >= len(fails), text.out
    if not fails:
        assert text.out.strip() or text.err.strip(), "`failures` printed nothing for a folder without failures"

    # the curated folder's summary, its report and its clip table tell the same story
    clips = _curated_clips(journey)
    assert cinfo["clips"] == report["clips"] == len(clips) > 0
    assert sum(s["clips"] for s in report["splits"].values()) == len(clips)
    assert report["ingest_failures"] == info["failures"]
    shown = (
        journey.readme_step("python -m mobjaverse_pipelines report").out + journey.readme_step("mobjaverse info").out
    )
    assert str(len(clips)) in shown and str(info["clips"]) in shown


# ---------------------------------------------------------------------------------------------------------------
# publishing


def test_published_folder_reads_with_datasets_duckdb_polars_without_project_code(journey, tmp_path):
    pub = journey.readme_step("mobjaverse publish")
    assert pub.rc == 0, pub.describe()
    folder = journey.work / _opt(pub, "--out")
    reader = REPO / ".venv" / "bin" / "python"  # the readers live in the full environment; no project code runs
    if not reader.is_file():
        pytest.skip("no .venv with datasets, duckdb and polars (make install)")
    r = subprocess.run(
        [str(reader), "-I", str(HERE / "read_published.py"), str(folder)],
        cwd=tmp_path,
        env={**_clean_env(), "HF_DATASETS_CACHE": str(tmp_path / "hf"), "HF_HUB_OFFLINE": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.stdout, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0 and not got["project_modules"], got["project_modules"]
    clips = _curated_clips(journey)
    per_split: dict[str, int] = {}
    for c in clips:
        per_split[c["split"]] = per_split.get(c["split"], 0) + 1
    assert got["datasets"] == got["duckdb"] == got["polars"] == per_split
    assert sorted(got["clip_ids"]) == sorted(c["clip_id"] for c in clips)
    assert got["unit_quaternions"]


# ---------------------------------------------------------------------------------------------------------------
# exports


def _exports(j: Journey) -> tuple[list[dict], list[Path], list[Step]]:
    """Every curated clip exported as GLB by ``mobjaverse export`` (a few at a time), with each command's step."""
    if "exports" not in j.cache:
        _, curated = _folders(j)
        clips = _curated_clips(j)
        (j.work / "exports").mkdir(exist_ok=True)
        cmds = [
            f".venv/bin/mobjaverse export {curated.name} {k} --out exports/clip{k:03d}.glb -q"
            for k in range(len(clips))
        ]
        with ThreadPoolExecutor(max(1, min(4, (os.cpu_count() or 2) // 2))) as pool:
            steps = list(pool.map(j.run, cmds))
        j.steps["exports"] = Step("mobjaverse export (every clip)", 0, "", "", sum(s.seconds for s in steps))
        j.cache["exports"] = (clips, [j.work / f"exports/clip{k:03d}.glb" for k in range(len(clips))], steps)
    return j.cache["exports"]


def test_every_clip_exports_and_validates(journey):
    clips, paths, steps = _exports(journey)
    failed = [s.describe() for s in steps if s.rc != 0]
    assert not failed, "\n\n".join(failed)
    readme_export = journey.readme_step("mobjaverse export")
    assert readme_export.rc == 0, readme_export.describe()
    reports = validate_gltf(*paths, journey.work / _opt(readme_export, "--out"))
    names = [f"{c['source_path']} ({c['clip_id']})" for c in clips] + [readme_export.cmd]
    bad = []
    for name, rep in zip(names, reports, strict=True):
        if rep["errors"] or rep["warnings"]:
            codes = sorted({m["code"] for m in rep["messages"] if m["severity"] <= 1})
            bad.append(f"{name}: {rep['errors']} errors, {rep['warnings']} warnings {codes}")
    assert not bad, f"{len(bad)} of {len(paths)} exports fail the Khronos validator:\n" + "\n".join(bad)


@pytest.mark.blender
def test_every_export_opens_in_blender_as_a_moving_character(journey):
    if BLENDER is None:
        pytest.skip("no Blender environment (make install-blender)")
    clips, paths, steps = _exports(journey)
    ok = [(c, p) for c, p, s in zip(clips, paths, steps, strict=True) if s.rc == 0]
    assert ok, "no clip exported"
    res = subprocess.run(
        [str(BLENDER), str(HERE / "blender_check.py"), "--", *(str(p) for _, p in ok)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    seen = {d["path"]: d for d in (json.loads(line) for line in res.stdout.splitlines() if line.startswith("{"))}
    _, curated = _folders(journey)
    meshed = {a["asset_id"] for a in _rows(curated, "assets", ["asset_id", "num_vertices"]) if a["num_vertices"]}
    bad = []
    for clip, path in ok:
        d = seen.get(str(path), {"error": "no report"})
        want_seconds = (clip["num_frames"] - 1) / clip["fps"]
        problems = [
            d.get("error") and f"import failed: {d['error']}",
            d.get("armatures") != 1 and f"{d.get('armatures')} armatures",
            d.get("bones") != clip["num_joints"] and f"{d.get('bones')} bones for {clip['num_joints']} joints",
            clip["num_frames"] > 1 and not d.get("actions") and "no action",
            d.get("seconds") is not None
            and abs(d["seconds"] - want_seconds) > 1.5 / clip["fps"]
            and f"action of {d['seconds']:.3f} s for {want_seconds:.3f} s",
            clip["asset_id"] in meshed and not d.get("skinned_meshes") and "no skinned mesh",
        ]
        problems = [p for p in problems if p]
        if problems:
            bad.append(f"{clip['source_path']} ({clip['clip_id']}): {', '.join(problems)}")
    assert not bad, f"{len(bad)} of {len(ok)} exports are not a moving character in Blender:\n" + "\n".join(bad)


# ---------------------------------------------------------------------------------------------------------------
# rendering


def test_render_draws_the_texture(journey):
    _, curated = _folders(journey)
    clip = _textured_clips(journey)[0]
    s = journey.step(
        "render",
        f".venv/bin/mobjaverse render {curated.name} --out renders-cli --clips {clip['clip_id']} "
        "--views 2 --frames 2 --size 96 --video none -q",
    )
    _works_or_names_extra(journey, s, "render")
    if journey.plain:
        return
    from PIL import Image

    images = sorted(p for p in (journey.work / "renders-cli").rglob("*.png"))
    assert images, f"render wrote no image: {s.out} {s.err}"
    most = max(_texture_pixels(np.asarray(Image.open(p).convert("RGB")).astype(int)) for p in images)
    assert most >= MIN_TEXTURE_PIXELS, f"no rendered image shows the texture's colour ({most} pixels at most)"


# ---------------------------------------------------------------------------------------------------------------
# the browser pages


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def browser():
    from tests.browser_helpers import launch_chromium

    yield from launch_chromium()


def _watched_page(browser, url: str):
    """A page that records console errors, page errors, failed requests and HTTP errors in ``page.problems``."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 860})
    page = ctx.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("console", lambda m: problems.append(f"console error: {m.text}") if m.type == "error" else None)
    page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url} ({r.failure})"))
    page.on("response", lambda r: problems.append(f"HTTP {r.status}: {r.url}") if r.status >= 400 else None)
    page.problems = problems
    page.goto(url)
    return page


def _canvas(page) -> np.ndarray:
    from PIL import Image

    png = page.locator("[data-testid=player-canvas]").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _shows_texture(page, name: str) -> int:
    """The most texture-coloured pixels in a few screenshots of the player canvas over half a second."""
    page.wait_for_timeout(500)
    best = 0
    for _ in range(3):
        best = max(best, _texture_pixels(_canvas(page)))
        page.wait_for_timeout(150)
    return best


def test_browse_site_in_chromium(journey, browser):
    s = journey.readme_step("mobjaverse browse")
    assert s.rc == 0, s.describe()
    site = journey.work / _opt(s, "--out")
    handler = functools.partial(_Quiet, directory=str(site))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    t.start()
    try:
        url = f"http://127.0.0.1:{httpd.server_address[1]}"
        page = _watched_page(browser, url + "/index.html")
        page.wait_for_load_state("networkidle")  # leaving earlier would abort the thumbnails' requests
        links = page.eval_on_selector_all("a.clip", "els => els.map(e => [e.textContent, e.getAttribute('href')])")
        assert len(links) == len(_curated_clips(journey)), links
        clip = _textured_clips(journey)[0]
        href = next(h for text, h in links if text == clip["clip_name"])
        page.goto(f"{url}/{href}")
        page.wait_for_selector("body[data-player]:not([data-player=loading])", state="attached", timeout=30000)
        assert page.get_attribute("body", "data-player") == "ready", page.locator("main").inner_text()[:500]
        pixels = _shows_texture(page, clip["clip_name"])
        from tests.browser_helpers import output_dir

        page.screenshot(path=str(output_dir("journeys") / f"browse-{journey.name}.png"), full_page=True)
        textured = pixels >= MIN_TEXTURE_PIXELS
        assert textured and not page.problems, (
            f"the 3D view of {clip['source_path']} shows {pixels} px of its texture (at least {MIN_TEXTURE_PIXELS}); "
            f"problems: {page.problems}"
        )
    finally:
        httpd.shutdown()
        httpd.server_close()
        t.join(10)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_review_app_in_chromium(journey, browser, tmp_path):
    _, curated = _folders(journey)
    port = _free_port()
    cmd = [".venv/bin/mobjaverse", "review", curated.name, "--host", "127.0.0.1", "--port", str(port)]
    if journey.plain:
        s = journey.run(shlex.join(cmd), timeout=60)
        assert s.names_extra("review"), s.describe()
        return
    log = tmp_path / "review.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=journey.work, env=journey.env, stdout=out, stderr=subprocess.STDOUT)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:  # bounded wait for the port to answer
            assert proc.poll() is None, f"review exited {proc.returncode}: {log.read_text()[-3000:]}"
            try:
                urllib.request.urlopen(url + "/login", timeout=2).read()
                break
            except OSError:
                assert time.monotonic() < deadline, f"review did not answer in 60 s: {log.read_text()[-3000:]}"
                time.sleep(0.3)
        page = _watched_page(browser, url + "/")
        page.fill("#name", "journey")
        page.keyboard.press("Enter")
        page.wait_for_selector("body[data-state=ready]", timeout=30000)
        textured = {Path(c["source_path"]).name for c in _textured_clips(journey)}
        for _ in range(len(_curated_clips(journey))):  # skip to a generated textured rig
            if Path(page.inner_text("dd[data-key=source]").strip()).name in textured:
                break
            before = page.get_attribute("body", "data-clip")
            page.keyboard.press("s")
            page.wait_for_selector(
                f'body:not([data-clip="{before}"]):is([data-state=ready], [data-state=done])',
                state="attached",
                timeout=30000,
            )
        source = page.inner_text("dd[data-key=source]").strip()
        assert Path(source).name in textured, f"the queue never showed a generated rig (last: {source})"
        pixels = _shows_texture(page, source)
        from tests.browser_helpers import output_dir

        page.screenshot(path=str(output_dir("journeys") / "review-full.png"))
        textured = pixels >= MIN_TEXTURE_PIXELS
        assert textured and not page.problems, (
            f"the review app shows {pixels} px of {source}'s texture (at least {MIN_TEXTURE_PIXELS}); "
            f"problems: {page.problems}"
        )
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


# ---------------------------------------------------------------------------------------------------------------
# TopoCap


def test_topocap_train_eval_retarget_animate(journey):
    train = journey.readme_step("topocap train")
    run = _opt(train, "--out")
    _, curated = _folders(journey)
    frames = journey.work / "frames"
    frames.mkdir(exist_ok=True)
    for k in range(8):  # a short "video" as a folder of frames
        (frames / f"{k:04d}.png").write_bytes(solid_png((30 * k, 120, 220 - 20 * k), size=32))
    rig = f"../shared/assets/generated/{GLTF_PLAN[0][0]}"
    animate = f".venv/bin/topocap animate --video frames --rig {rig} --out anim.glb --bvh anim.bvh --threads 1 "
    if journey.plain:
        for prefix in ("topocap train", "topocap eval", "topocap retarget"):
            s = journey.readme_step(prefix)
            assert s.names_extra("torch"), s.describe()
        s = journey.step("animate", animate + f"--checkpoint {run}")
        assert s.names_extra("torch"), s.describe()
        return
    assert train.rc == 0 and (journey.work / run / "final.pt").is_file(), train.describe()
    ev = journey.step("eval-json", f"{journey.readme_step('topocap eval').cmd} --json --threads 1")
    assert ev.rc == 0, ev.describe()
    rows = json.loads(ev.out)
    model_rows = [r for r in rows if r["model"] == "cvae"]
    assert model_rows and all(np.isfinite(r["mpjpe"]) and r["clips"] > 0 for r in model_rows), rows
    assert {r["split"] for r in model_rows} <= {c["split"] for c in _curated_clips(journey)}
    rt = journey.readme_step("topocap retarget")
    assert rt.rc == 0, rt.describe()
    rt_out = journey.work / _opt(rt, "--out")
    assert (rt_out / "retarget.bvh").read_text().startswith("HIERARCHY")
    # a flow model on rendered videos of a few clips, then a rig animated from a folder of frames
    steps = [
        journey.step("videos-copy", f"rm -rf videos-data && cp -r {curated.name} videos-data"),
        journey.step("render-videos", ".venv/bin/topocap render-videos --data videos-data --size 32 --limit 4 -q"),
        journey.step(
            "train-flow",
            ".venv/bin/topocap train flow --data videos-data --config flow_smoke --out runs/flow --steps 3 "
            f"--threads 1 -q model.cvae_checkpoint={run}",
        ),
        journey.step("animate", animate + "--checkpoint runs/flow"),
    ]
    for s in steps:
        assert s.rc == 0, s.describe()
    assert (journey.work / "anim.bvh").read_text().startswith("HIERARCHY")
    bad = [
        r for r in validate_gltf(rt_out / "retarget.glb", journey.work / "anim.glb") if r["errors"] or r["warnings"]
    ]
    assert not bad, bad

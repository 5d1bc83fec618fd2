"""Rendering and VLM-stage benchmark.

1. Frames per second at 256 px on the CPU, one core, for the pyrender backend (OSMesa, ``LP_NUM_THREADS=1``)
   and for Blender Workbench (one worker process) on the same clips: a generated skinned mesh of about
   20k triangles (the goal: at least 30 frames/s per core) and, when ``../shared/assets`` is there, the Fox.
   A frame is one posed mesh seen from one camera: posing (LBS), upload, draw and read-back. Printed:
   frames/s of each backend, the pyrender/Workbench ratio (measured in the same run), and the goal.
2. The vlm_filter judge's clips per second against the fake OpenAI-compatible server (``mobjaverse_pipelines.vlm.
   fake_server``) answering after 1 s: with ``concurrency`` requests in flight it must reach about
   ``concurrency`` clips/s; the baseline is concurrency 1 in the same run, and the server's peak
   in-flight count is printed.

Run: ``python -m benchmarks.bench_render [--frames 48] [--concurrency 8] [--no-workbench]``.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

os.environ.setdefault("LP_NUM_THREADS", "1")  # llvmpipe (OSMesa) on one core: a per-core figure

import numpy as np  # noqa: E402

log = logging.getLogger("bench_render")

ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"
GOAL_FPS = 30.0


def skinned_20k():
    """A generated clip with a tube mesh of about 20k triangles skinned to 24 joints, and its asset."""
    from mobjaverse import synthetic
    from mobjaverse.data import Asset

    clip = synthetic.make_clip(0, num_joints=24, num_frames=120, seed=11)
    mesh, skin = synthetic.tube_mesh(clip.skeleton, radius=0.03, sides=24, rings=20)
    return clip, Asset(clip.asset_id, clip.skeleton, clip.provenance, mesh, skin)


def fox():
    p = ASSETS / "gltf" / "Fox.glb"
    if not p.is_file():
        return None
    from mobjaverse.readers import read_file

    r = read_file(p)
    return r.clips[0], r.assets[0]


def _cpu(backend) -> float:
    """CPU seconds of this process and, for Workbench, of its Blender worker (all threads)."""
    t = time.process_time()
    proc = getattr(backend, "proc", None)
    if proc is not None:
        import psutil

        c = psutil.Process(proc.pid).cpu_times()
        t += c.user + c.system
    return t


def frames_per_second(backend, clip, asset, frames: int, size: int = 256) -> dict:
    from mobjaverse.render import RenderOptions, pose_clip, render_geometry

    opts = RenderOptions(views=1, frames=frames, size=size)
    render_geometry(pose_clip(clip, asset, 2), opts.replace(frames=2), backend)  # warm: context, shaders, worker
    t0, c0 = time.perf_counter(), _cpu(backend)
    geo = pose_clip(clip, asset, frames)
    c_pose = _cpu(backend) - c0
    render_geometry(geo, opts, backend)
    wall, cpu = time.perf_counter() - t0, _cpu(backend) - c0
    n = len(geo.frames)
    return {"fps": n / wall, "cpu_fps": n / cpu, "pose_ms": 1e3 * c_pose / n, "frames": n, "triangles": len(geo.faces)}


def bench_renderers(frames: int, workbench: bool) -> None:
    from mobjaverse.render import get_backend

    cases = [("skinned 20k tris", *skinned_20k())]
    f = fox()
    if f is not None:
        cases.append(("Fox.glb", *f))
    backends = [("pyrender", get_backend("pyrender"))]
    if workbench:
        try:
            backends.append(("workbench", get_backend("workbench")))
        except ImportError as e:
            log.warning("workbench skipped: %s", e)
    log.info(
        "frames/s at 256 px, one core (LP_NUM_THREADS=%s); goal >= %.0f for a 20k-triangle skinned mesh",
        os.environ.get("LP_NUM_THREADS"),
        GOAL_FPS,
    )
    log.info("frames/s per CPU-second (all threads of the process and its worker) is the per-core figure; the")
    log.info("wall-clock figure depends on what else the machine runs")
    log.info(
        "%-18s %9s %-10s %14s %12s %12s %s",
        "clip",
        "triangles",
        "backend",
        "frames/CPU-s",
        "frames/s wall",
        "pose CPU ms",
        "vs goal",
    )
    for name, clip, asset in cases:
        results = {}
        for bname, b in backends:
            r = frames_per_second(b, clip, asset, frames)
            results[bname] = r["cpu_fps"]
            log.info(
                "%-18s %9d %-10s %14.1f %12.1f %12.2f %.2fx",
                name,
                r["triangles"],
                bname,
                r["cpu_fps"],
                r["fps"],
                r["pose_ms"],
                r["cpu_fps"] / GOAL_FPS,
            )
        if "workbench" in results:
            log.info(
                "%-18s pyrender / workbench = %.1fx (per CPU-second)", name, results["pyrender"] / results["workbench"]
            )
    for _, b in backends:
        b.close()


def bench_vlm(concurrency: int, latency_s: float = 1.0) -> None:
    from mobjaverse import synthetic
    from mobjaverse_pipelines.vlm import JudgeRequest, make_judge
    from mobjaverse_pipelines.vlm.fake_server import FakeVLM

    rgb = np.full((2, 2, 64, 64, 3), 180, np.uint8)
    log.info("\nvlm_filter judge against the fake server, %.1f s per reply", latency_s)
    log.info("%-12s %6s %9s %14s %s", "concurrency", "clips", "clips/s", "peak in flight", "vs baseline")
    base = None
    for c, n in ((1, 4), (concurrency, 4 * concurrency)):
        reqs = [JudgeRequest(synthetic.make_clip(i, num_joints=6, num_frames=8), rgb) for i in range(n)]
        with FakeVLM(latency_s=latency_s) as server:
            judge = make_judge(
                "openai", {"base_url": server.base_url, "api_key_env": None, "concurrency": c, "timeout_s": 30}
            )
            t0 = time.perf_counter()
            verdicts = judge.judge_many(reqs)
            rate = n / (time.perf_counter() - t0)
        assert all(v.label == "dynamic_meaningful" for v in verdicts)
        base = base or rate
        log.info("%-12d %6d %9.2f %14d %.1fx", c, n, rate, server.max_in_flight, rate / base)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_render", description=__doc__)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--no-workbench", action="store_true")
    args, _ = ap.parse_known_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    bench_renderers(args.frames, not args.no_workbench)
    bench_vlm(args.concurrency)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""FBX benchmark: the native reader (ufbx) against the warm Blender pool, per asset and in a mixed ingest.

1. Per asset: every FBX of ``../shared/assets/fbx`` read by :func:`mobjaverse.readers.fbx.read_fbx` in this
   process and through a warm one-worker :class:`BlenderPool`, alternately file by file, ``--repeat`` passes
   (both see the same load on a shared machine). Printed: mean seconds per asset for each, and their ratio.
2. Mixed ingest: ``--files`` files (200 by default), a third of them FBX (the shared files, each copy with a
   distinct trailing comment so that none is a duplicate of another) and the rest generated GLBs (J = 24,
   T = 60), ingested end to end by ``mobjaverse.ingest.ingest`` once with FBX read natively and once
   with ``engine="blender"`` for FBX files (the Blender path as it was the default for FBX), one executor
   worker each. Printed: seconds for each and the ratio.

Run: ``python -m benchmarks.bench_fbx [--repeat N] [--files N] [--assets DIR]``.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from pathlib import Path

log = logging.getLogger("bench_fbx")

DEFAULT_ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"


def per_asset(files: list[Path], repeat: int, fps: float) -> dict:
    from mobjaverse.readers.base import IngestError
    from mobjaverse.readers.blender import BlenderPool
    from mobjaverse.readers.fbx import read_fbx

    def native(f):
        try:
            read_fbx(f, fps=fps)
        except IngestError:
            pass

    for f in files:
        native(f)
    nat: list[float] = []
    bl: list[float] = []
    with BlenderPool(workers=1) as pool:
        list(pool.imap(files[:1], fps=fps))  # the worker's start-up and first asset are not the steady state
        for _ in range(repeat):
            for f in files:
                t = time.perf_counter()
                native(f)
                nat.append(time.perf_counter() - t)
                t = time.perf_counter()
                list(pool.imap([f], fps=fps))
                bl.append(time.perf_counter() - t)
    return {"native_s": statistics.mean(nat), "blender_s": statistics.mean(bl)}


def _mixed_inputs(root: Path, assets: Path, n: int) -> None:
    """``n // 3`` FBX copies (the shared files in turn, each with a distinct trailing comment, which FBX readers
    ignore, so that no copy is a duplicate of another) and generated GLBs (J = 24, T = 60) for the rest."""
    from mobjaverse import synthetic
    from mobjaverse.writers.gltf import write_gltf

    fbx = sorted((assets / "fbx").glob("*.fbx"))
    n_fbx = n // 3
    for i in range(n_fbx):
        data = fbx[i % len(fbx)].read_bytes()
        (root / f"f{i:04d}.fbx").write_bytes(data + f"\n; copy {i}\n".encode())
    for i in range(n - n_fbx):
        clip = synthetic.make_clip(i, num_joints=24, num_frames=60)
        write_gltf(clip, root / f"g{i:04d}.glb", synthetic.make_asset(clip))


def mixed(assets: Path, n: int) -> dict:
    """Seconds and clips of one ingest of the mixed set with FBX read natively, and one with FBX routed to
    Blender by the reader table (its entry before the native reader; the executor forks, so its workers see
    the same table)."""
    from mobjaverse import readers
    from mobjaverse.ingest import IngestOptions, ingest

    out = {}
    native_entry = readers.READERS[".fbx"]
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "in"
        src.mkdir()
        _mixed_inputs(src, assets, n)
        for label in ("native", "blender"):
            readers.READERS[".fbx"] = native_entry if label == "native" else BLENDER_ENTRY
            try:
                t = time.perf_counter()
                s = ingest([src], Path(tmp) / f"out_{label}", options=IngestOptions(), progress=False)
                out[label] = {"seconds": time.perf_counter() - t, "clips": s.clips, "failures": dict(s.failures)}
            finally:
                readers.READERS[".fbx"] = native_entry
    return out


BLENDER_ENTRY = ("blender", "mobjaverse.readers.blender:read_blender")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--files", type=int, default=200)
    ap.add_argument("--assets", type=Path, default=DEFAULT_ASSETS)
    ap.add_argument("--fps", type=float, default=30.0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    files = sorted((args.assets / "fbx").glob("*.fbx"))
    if not files:
        print(f"no FBX files under {args.assets / 'fbx'}")
        return {}
    a = per_asset(files, args.repeat, args.fps)
    ratio = a["blender_s"] / a["native_s"]
    print(
        f"per asset ({len(files)} FBX files x {args.repeat}): native {a['native_s'] * 1e3:.2f} ms, "
        f"warm Blender pool {a['blender_s'] * 1e3:.1f} ms, ratio {ratio:.1f}x"
    )
    m = mixed(args.assets, args.files)
    mratio = m["blender"]["seconds"] / m["native"]["seconds"]
    print(
        f"mixed ingest of {args.files} files (a third FBX): native FBX {m['native']['seconds']:.2f} s "
        f"({m['native']['clips']} clips), Blender FBX {m['blender']['seconds']:.2f} s "
        f"({m['blender']['clips']} clips), ratio {mratio:.1f}x"
    )
    return {"per_asset": a, "per_asset_ratio": ratio, "mixed": m, "mixed_ratio": mratio}


if __name__ == "__main__":
    main()

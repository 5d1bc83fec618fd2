"""``make demo``: ingest real assets (or generated ones), curate them, print the summary and the report.

    python -m mobjaverse_pipelines.demo --assets ../shared/assets --out demo_out [--workers 2]

Without the assets folder, the demo writes a small corpus itself (glTF with skinned tube meshes and BVH
files of several topologies, plus two broken files) so it runs anywhere.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
from pathlib import Path

import numpy as np

from mobjaverse import synthetic
from mobjaverse.ingest import IngestOptions, ingest

from . import DEFAULT_CONFIG
from .executors import make_executor
from .report import write_report
from .runner import Pipeline

log = logging.getLogger("mobjaverse_pipelines.demo")

#: (legs, spine, leg_len, tail, head) of the generated creatures: serpentine, biped, quadruped, hexapod, octopod.
CREATURES = [(0, 8, 0, 0, 1), (2, 4, 3, 0, 2), (4, 4, 3, 2, 2), (6, 5, 2, 1, 1), (8, 4, 3, 0, 1)]


def generate_assets(folder: Path, clips_per_rig: int = 3, seed: int = 0) -> Path:
    """Write a small corpus of glTF and BVH files (and two broken files) into ``folder``."""
    from mobjaverse.writers.bvh import write_bvh
    from mobjaverse.writers.gltf import write_gltf

    folder.mkdir(parents=True, exist_ok=True)
    k = 0
    for r, (legs, spine, leg_len, tail, head) in enumerate(CREATURES):
        parents = synthetic.creature_parents(legs, spine, leg_len, tail, head)
        for c in range(clips_per_rig):
            clip = synthetic.make_clip(k, parents=parents, num_frames=48 + 16 * c, seed=seed)
            if c == clips_per_rig - 1:  # a clip that barely moves, for the static-motion filter
                m = clip.motion
                frozen = np.repeat(m.rotations[:1], m.num_frames, axis=0)
                clip = clip.replace(motion=m.__class__(m.fps, frozen, np.zeros_like(m.offsets)))
            if r % 2 == 0:
                write_gltf(clip, folder / f"rig{r}_clip{c}.glb", asset=synthetic.make_asset(clip))
            else:
                write_bvh(clip, folder / f"rig{r}_clip{c}.bvh")
            k += 1
    (folder / "broken_empty.glb").write_bytes(b"")
    (folder / "broken_cut.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition")
    return folder


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mobjaverse_pipelines.demo", description=__doc__)
    ap.add_argument("--assets", default="../shared/assets", help="folder of real assets (generated when absent)")
    ap.add_argument("--out", default="demo_out", help="output folder (recreated)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--config", default=str(DEFAULT_CONFIG))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    assets = Path(args.assets)
    if not assets.is_dir():
        sys.stdout.write(f"{assets} is absent: generating a small corpus instead\n")
        assets = generate_assets(out / "generated")
    sys.stdout.write(f"\n== ingest {assets} ==\n")
    summary = ingest([assets], out / "ingest", workers=args.workers, options=IngestOptions(fps=30.0))
    sys.stdout.write(summary.table() + "\n")
    sys.stdout.write("\n== curate ==\n")
    pipeline = Pipeline.from_yaml(args.config)
    with make_executor(None, args.workers) as ex:
        pipeline.run(out / "ingest", out / "curated", ex, progress=True)
    report = write_report(out / "curated")
    sys.stdout.write("\n" + Path(report).read_text() + "\n")
    sys.stdout.write(f"dataset: {out / 'curated'}  report: {report}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The ``mobjaverse render`` subcommand: arguments and the run (the parser is built without importing a backend)."""

from __future__ import annotations

import argparse
import logging
import sys


def add_parser(sub, func) -> argparse.ArgumentParser:
    p = sub.add_parser("render", help="render clips of a dataset folder: frames, contact sheet, MP4/GIF preview")
    p.add_argument("dataset", help="dataset folder (ingest output or curated)")
    p.add_argument("--out", required=True, help="output folder (one folder per clip; resumes when rerun)")
    p.add_argument("--clips", default=None, help="comma-separated clip ids (default: every clip)")
    p.add_argument("--views", type=int, default=4, help="K cameras on a ring around the clip")
    p.add_argument("--frames", type=int, default=8, help="M frames spread over each clip (0: every frame)")
    p.add_argument("--size", type=int, default=512, help="image side in pixels")
    p.add_argument("--backend", default="pyrender", help="pyrender (OSMesa/EGL) or workbench (Blender)")
    p.add_argument("--assets", default=None, help="folder whose asset table to use (default: the dataset's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the camera ring's jitter")
    p.add_argument("--jitter", type=float, default=0.0, help="random turn of the camera ring, +- degrees")
    p.add_argument("--elevation", type=float, default=15.0, help="camera elevation in degrees")
    p.add_argument(
        "--layout",
        choices=["preview", "ring"],
        default="preview",
        help="preview: front, three-quarter, back, side, ... views following the root; ring: K views spread evenly",
    )
    p.add_argument(
        "--fill",
        type=float,
        default=0.9,
        help="each camera frames the clip to fill this share of the image (0: --distance)",
    )
    p.add_argument("--distance", type=float, default=3.0, help="with --fill 0: camera distance in half diagonals")
    p.add_argument("--skeleton", action="store_true", help="draw the skeleton over the images")
    p.add_argument("--depth", action="store_true", help="also write depth maps (.npy)")
    p.add_argument("--mask", action="store_true", help="also write silhouette masks")
    p.add_argument("--no-textures", action="store_true", help="shade every mesh in clay grey")
    p.add_argument("--video", choices=["mp4", "gif", "none"], default="mp4", help="preview format")
    p.add_argument("--overwrite", action="store_true", help="render clips already rendered again")
    from .. import cliutil

    cliutil.add_verbosity(p)
    p.set_defaults(func=func)
    return p


def run(args: argparse.Namespace) -> int:
    from .batch import render_dataset
    from .renderer import PREVIEW_FRAMING, RenderOptions

    opts = RenderOptions(
        views=args.views,
        frames=args.frames,
        size=args.size,
        seed=args.seed,
        azimuth_jitter_deg=args.jitter,
        elevation_deg=args.elevation,
        distance=args.distance,
        layout=args.layout,
        fill=args.fill,
        track=args.layout == "preview",
        capsule_color=PREVIEW_FRAMING["capsule_color"] if args.layout == "preview" else None,
        skeleton=args.skeleton,
        depth=args.depth,
        mask=args.mask,
        textures=not args.no_textures,
    )
    ids = [c for c in args.clips.split(",") if c] if args.clips else None
    try:
        summary = render_dataset(
            args.dataset,
            args.out,
            ids,
            opts,
            args.backend,
            assets_dir=args.assets,
            video=None if args.video == "none" else args.video,
            overwrite=args.overwrite,
            progress=not args.quiet,
        )
    except (ImportError, FileNotFoundError, ValueError) as e:
        logging.getLogger("mobjaverse").error("%s", e)
        return 2
    sys.stdout.write(f"rendered into {args.out}\n{summary.table()}\n")
    return 1 if summary.failed and not summary.rendered else 0

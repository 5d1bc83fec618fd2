"""The ``mobjaverse render`` subcommand: arguments and the run (the parser is built without importing a backend)."""

from __future__ import annotations

import argparse
import contextlib
import sys

from .. import cliutil

#: the largest image side and view count accepted: each image is size x size x 4 bytes per view and frame
MAX_SIZE = 8192
MAX_VIEWS = 360


def add_parser(sub, func) -> argparse.ArgumentParser:
    from .renderer import BACKENDS

    p = sub.add_parser("render", help="render clips of a dataset folder: frames, contact sheet, MP4/GIF preview")
    p.add_argument("dataset", help="dataset folder or URL (ingest output or curated)")
    p.add_argument("--out", required=True, help="output folder (one folder per clip; resumes when rerun)")
    p.add_argument("--clips", default=None, help="comma-separated clip ids (default: every clip)")
    p.add_argument(
        "--views", type=cliutil.int_range(1, MAX_VIEWS), default=4, help="K cameras on a ring around the clip"
    )
    p.add_argument(
        "--frames",
        type=cliutil.non_negative_int,
        default=8,
        help="M frames spread over each clip (0: every frame)",
    )
    p.add_argument("--size", type=cliutil.int_range(1, MAX_SIZE), default=512, help="image side in pixels")
    p.add_argument(
        "--backend", choices=sorted(BACKENDS), default="pyrender", help="pyrender (OSMesa/EGL) or workbench (Blender)"
    )
    p.add_argument("--assets", default=None, help="folder or URL whose asset table to use (default: the dataset's)")
    p.add_argument("--seed", type=cliutil.non_negative_int, default=0, help="seed of the camera ring's jitter")
    p.add_argument(
        "--jitter", type=cliutil.float_range(0, 180), default=0.0, help="random turn of the camera ring, +- degrees"
    )
    p.add_argument("--elevation", type=cliutil.float_range(-90, 90), default=15.0, help="camera elevation in degrees")
    p.add_argument(
        "--layout",
        choices=["preview", "ring"],
        default="preview",
        help="preview: front, three-quarter, back, side, ... views following the root; ring: K views spread evenly",
    )
    p.add_argument(
        "--fill",
        type=cliutil.float_range(0, 1),
        default=0.9,
        help="each camera frames the clip to fill this share of the image (0: --distance)",
    )
    p.add_argument(
        "--distance",
        type=cliutil.positive_float,
        default=3.0,
        help="with --fill 0: camera distance in half diagonals of the clip's box",
    )
    p.add_argument("--skeleton", action="store_true", help="draw the skeleton over the images")
    p.add_argument("--depth", action="store_true", help="also write depth maps (.npy)")
    p.add_argument("--mask", action="store_true", help="also write silhouette masks")
    p.add_argument("--no-textures", action="store_true", help="shade every mesh in clay grey")
    p.add_argument("--video", choices=["mp4", "gif", "none"], default="mp4", help="preview format")
    p.add_argument("--overwrite", action="store_true", help="render clips already rendered again")
    cliutil.add_verbosity(p)
    p.set_defaults(func=func)
    return p


def run(args: argparse.Namespace) -> int:
    """Render; bad arguments, unknown clip ids and a missing backend are user errors (one line, exit 2), before
    anything is rendered. Exit 1 when every clip failed."""
    from ..shards import ShardReader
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
    ids = [c.strip() for c in args.clips.split(",") if c.strip()] if args.clips is not None else None
    if ids == []:
        raise cliutil.UserError(f"--clips {args.clips!r} names no clip")
    with contextlib.ExitStack() as stack:
        dataset = stack.enter_context(cliutil.local_dataset(args.dataset))
        assets = None
        if args.assets is not None:
            assets = stack.enter_context(cliutil.local_dataset(args.assets, "assets", what="--assets folder"))
        if ids is not None:
            known = set(ShardReader(dataset, "clips").ids)
            unknown = [c for c in ids if c not in known]
            if unknown:
                more = f" and {len(unknown) - 3} more" if len(unknown) > 3 else ""
                raise cliutil.UserError(
                    f"--clips: no clip {', '.join(map(repr, unknown[:3]))}{more} in {args.dataset} "
                    f"({len(known)} clips; `mobjaverse info {args.dataset}` summarises them)"
                )
        summary = render_dataset(
            dataset,
            args.out,
            ids,
            opts,
            args.backend,
            assets_dir=assets,
            video=None if args.video == "none" else args.video,
            overwrite=args.overwrite,
            progress=not args.quiet,
        )
    sys.stdout.write(f"rendered into {args.out}\n{summary.table()}\n")
    if summary.failed and not summary.rendered and not summary.skipped:
        cliutil.error("mobjaverse", f"every clip failed to render ({len(summary.failed)}); see the table above")
        return 1
    return 0

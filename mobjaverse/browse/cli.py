"""``mobjaverse browse DATASET --out SITE``: the subcommand (registered by :mod:`mobjaverse.cli`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .. import cliutil


def _browse(args: argparse.Namespace) -> int:
    from .site import build_site

    try:
        with cliutil.local_dataset(args.dataset) as dataset:
            res = build_site(
                dataset,
                args.out,
                limit=args.limit,
                three_d=not args.no_3d,
                render=args.render,
                max_glb_mb=args.max_glb_mb,
                progress=not args.quiet,
            )
    except (FileNotFoundError, FileExistsError) as e:
        raise cliutil.UserError(str(e)) from None
    index = Path(args.out).resolve() / "index.html"
    sys.stdout.write(
        f"wrote {res.clips} clip pages ({res.with_3d} with the 3D view, {res.with_previews} with "
        f"previews) into {args.out}; open {index.as_uri()}\n"
    )
    if res.failed:
        sys.stdout.write(f"{len(res.failed)} clips have no 3D view (see the warnings)\n")
    return 0


def register(sub) -> None:
    p = sub.add_parser("browse", help="write a static HTML browser of a dataset (opens from disk or any web server)")
    p.add_argument("dataset", help="dataset folder or URL: a curated folder or an ingest folder")
    p.add_argument("--out", required=True, help="site folder to write (new, empty, or a site written before)")
    p.add_argument("--limit", type=cliutil.positive_int, default=None, help="only the first N clips")
    p.add_argument("--no-3d", action="store_true", help="no GLB exports and no 3D player (a smaller site)")
    p.add_argument(
        "--render",
        action="store_true",
        help="render previews of clips that have none (mobjaverse.render, the render extra)",
    )
    p.add_argument(
        "--max-glb-mb",
        type=cliutil.positive_float,
        default=64.0,
        help="leave out the 3D view of a clip whose GLB is larger than this",
    )
    cliutil.add_verbosity(p)
    p.set_defaults(func=_browse)

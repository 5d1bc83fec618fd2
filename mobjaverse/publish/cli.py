"""``mobjaverse publish CURATED --out DIR``: the subcommand (registered by :mod:`mobjaverse.cli`)."""

from __future__ import annotations

import argparse
import sys

from .. import cliutil


def _publish(args: argparse.Namespace) -> int:
    from .build import publish

    try:
        with cliutil.local_dataset(args.curated, what="curated folder") as curated:
            res = publish(
                curated,
                args.out,
                lists=args.lists,
                splits=args.split,
                name=args.name,
                repo=args.push,
                overwrite=args.overwrite,
                max_file_bytes=int(args.max_file_mb * (1 << 20)),
                assets=args.assets,
                progress=not args.quiet,
            )
    except FileExistsError as e:
        raise cliutil.UserError(str(e)) from None
    clips = sum(s["clips"] for s in res.splits.values())
    sys.stdout.write(
        f"published {clips} clips to {res.out}: "
        + ", ".join(f"{k} {v['clips']}" for k, v in res.splits.items())
        + f" ({len(res.files)} files)\n"
    )
    if args.push:
        from .push import push

        try:
            url = push(res.out, args.push, token=args.token, endpoint=args.endpoint, private=args.private)
        except ImportError:
            raise
        except Exception as e:  # network, authentication, refusal by the Hub: one line, the folder stays
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise cliutil.UserError(
                f"push to {args.push} failed ({type(e).__name__}: {first}); the dataset is in {res.out}"
            ) from e
        sys.stdout.write(f"pushed to {args.push}: {url}\n")
    return 0


def register(sub) -> None:
    p = sub.add_parser("publish", help="write a Hugging Face-ready dataset folder from a curated folder")
    p.add_argument("curated", help="curated folder or URL (the output of the curation pipeline)")
    p.add_argument("--out", required=True, help="dataset folder to write (README.md, data/, meta/, images/)")
    p.add_argument(
        "--lists",
        action="store_true",
        help="also write the motion arrays as nested fixed-size lists (<name>_list columns)",
    )
    p.add_argument(
        "--assets",
        action="store_true",
        help="also publish the rigs (mesh, skin, textures) of the clips as the 'assets' configuration",
    )
    p.add_argument("--split", action="append", help="publish only this split (repeatable; default all)")
    p.add_argument("--name", default=None, help="dataset display name in the card (default: the --out folder name)")
    p.add_argument("--overwrite", action="store_true", help="replace --out when it exists")
    p.add_argument("--max-file-mb", type=cliutil.positive_float, default=512, help="cut split files at about this")
    p.add_argument("--push", metavar="REPO", default=None, help="then upload to this Hub dataset repository")
    p.add_argument("--private", action="store_true", help="create the Hub repository private")
    p.add_argument("--endpoint", default=None, help="Hub endpoint URL (default: $HF_ENDPOINT or huggingface.co)")
    p.add_argument("--token", default=None, help="Hub token (default: $HF_TOKEN or the logged-in token)")
    cliutil.add_verbosity(p)
    p.set_defaults(func=_publish)

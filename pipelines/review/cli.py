"""``mobjaverse review DATASET`` (serve the review app) and ``mobjaverse review export DATASET`` (Parquet).

Registered into the ``mobjaverse`` command line through the ``mobjaverse.commands`` entry point.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

log = logging.getLogger(__name__)

TOKEN_ENV = "MOBJAVERSE_REVIEW_TOKEN"


def register(sub) -> None:
    """Add ``mobjaverse review``; imports nothing of the web app (its extra is needed only to serve)."""
    from mobjaverse import cliutil

    from .queue import PRIORITIES, SELECTIONS

    p = sub.add_parser(
        "review",
        help="the manual review web app (stage 4), or `review export DATASET` for its decisions as Parquet",
        description="Serve the review queue of DATASET (a curated or ingest folder):\n"
        "    mobjaverse review DATASET [--host 127.0.0.1] [--port 8765]\n"
        "Write its decisions as a Parquet table:\n"
        "    mobjaverse review export DATASET [--out FILE] [--all]",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("dataset", help="the folder to review (or the word 'export', followed by the folder)")
    p.add_argument("export_dataset", nargs="?", help=argparse.SUPPRESS)
    p.add_argument("--db", type=Path, default=None, help="review database (default: DATASET/review/review.sqlite)")
    s = p.add_argument_group("serving")
    s.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind; other than loopback needs a token or passwords (default: %(default)s)",
    )
    s.add_argument("--port", type=_port, default=8765, help="port (default: %(default)s)")
    s.add_argument(
        "--token-file", type=Path, default=None, help=f"file holding the shared access token (or set {TOKEN_ENV})"
    )
    s.add_argument(
        "--passwords",
        type=Path,
        default=None,
        help="per-reviewer password file (lines made by `python -m mobjaverse_pipelines.review.auth NAME`)",
    )
    s.add_argument(
        "--select",
        choices=SELECTIONS,
        default="all",
        help="queue: all clips, the VLM-flagged ones, or a sample per category",
    )
    s.add_argument(
        "--per-category", type=cliutil.positive_int, default=50, help="clips per category with --select sample"
    )
    s.add_argument("--priority", choices=PRIORITIES, default="dataset", help="queue order (default: %(default)s)")
    s.add_argument(
        "--double-review",
        type=_fraction,
        default=0.0,
        help="fraction of clips that two reviewers see, for the agreement figure (default: 0)",
    )
    s.add_argument(
        "--seed",
        type=cliutil.non_negative_int,
        default=0,
        help="seed of the sample, random order and double-review draw",
    )
    s.add_argument(
        "--lease-minutes",
        type=cliutil.positive_float,
        default=10.0,
        help="a clip returns to the queue when its reviewer is idle this long (default: 10)",
    )
    s.add_argument(
        "--reasons",
        default=None,
        help="comma-separated rejection reasons, keys 1.. in order (default: the app's own list: tearing, "
        "twisting, implausible_structure, static, other)",
    )
    s.add_argument("--secure-cookies", action="store_true", help="mark cookies Secure (behind an HTTPS proxy)")
    s.add_argument(
        "--allowed-host",
        action="append",
        default=[],
        help="a host name browsers reach the app by, besides the bound address",
    )
    e = p.add_argument_group("export")
    e.add_argument("--out", type=Path, default=None, help="Parquet file (default: DATASET/review/decisions.parquet)")
    e.add_argument("--all", action="store_true", help="include undone decisions")
    p.set_defaults(func=run)


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0 to 65535, got {v}")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"a fraction is 0 to 1, got {text}")
    return v


def run(args: argparse.Namespace) -> int:
    """The command; user errors (ValueError, a missing file, a missing extra) go up to the command line's one
    ``mobjaverse: error:`` line, exit 2 (:func:`mobjaverse.cliutil.run`)."""
    from mobjaverse import cliutil

    try:
        if args.dataset == "export" and args.export_dataset:
            return _export(args, Path(args.export_dataset))
        if args.export_dataset:
            raise ValueError(f"unexpected argument {args.export_dataset!r} (did you mean `review export ...`?)")
        return _serve(args)
    except (ValueError, FileNotFoundError) as e:
        raise cliutil.UserError(str(e)) from e


def _db_path(args, review_dir: Path) -> Path:
    return args.db if args.db is not None else review_dir / "review.sqlite"


def _export(args, dataset: Path) -> int:
    from .db import ReviewDB
    from .export import export_decisions
    from .queue import resolve_source

    source = resolve_source(dataset)
    path = _db_path(args, source.review_dir)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no review database (start `mobjaverse review {dataset}` first)")
    out = args.out or source.review_dir / "decisions.parquet"
    n = export_decisions(ReviewDB(path), out, include_undone=args.all)
    sys.stdout.write(f"wrote {n} decisions to {out}\n")
    return 0


def _token(args) -> str | None:
    if args.token_file is not None:
        token = args.token_file.read_text().strip()
        if not token:
            raise ValueError(f"{args.token_file}: the token file is empty")
        return token
    return os.environ.get(TOKEN_ENV) or None


def _serve(args) -> int:
    try:
        import uvicorn

        from .app import AppConfig, ReviewApp
    except ImportError as e:
        raise ImportError(f"the review app needs its extra: pip install 'mobjaverse[review]' ({e})") from e
    from .auth import Auth, is_loopback
    from .db import ReviewDB
    from .queue import build_queue, resolve_source

    auth = Auth.make(token=_token(args), passwords=args.passwords)
    auth.check_bind(args.host)
    from .app import DEFAULT_REASONS

    given = ",".join(DEFAULT_REASONS) if args.reasons is None else args.reasons
    reasons = tuple(r.strip() for r in given.split(",") if r.strip())
    if not reasons or len(reasons) > 9 or len(set(reasons)) != len(reasons):
        raise ValueError(f"--reasons: 1 to 9 distinct reasons, got {given!r}")
    source = resolve_source(args.dataset)
    db = ReviewDB(_db_path(args, source.review_dir), lease_seconds=args.lease_minutes * 60)
    entries = build_queue(source, args.select, args.priority, args.per_category, args.double_review, args.seed)
    counts = db.sync_clips(entries)
    hosts = ("127.0.0.1", "localhost", "::1", "[::1]") if is_loopback(args.host) else (args.host,)
    config = AppConfig(
        reasons=reasons, auth=auth, secure_cookies=args.secure_cookies, allowed_hosts=(*hosts, *args.allowed_host)
    )
    app = ReviewApp(db, source, config)
    progress = db.progress()
    sys.stdout.write(
        f"reviewing {source.clips} ({counts['selected']} clips in the queue, {counts['added']} new, "
        f"{progress['done']} done); decisions in {db.path}\n"
        f"open http://{args.host}:{args.port}/ (Ctrl+C stops)\n"
    )
    sys.stdout.flush()
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", access_log=False)
    return 0

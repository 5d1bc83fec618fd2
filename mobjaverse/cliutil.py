"""What every command line of the project shares: one error style, exit codes, ``-v``/``-q``, ``--version``, JSON.

Exit codes: 0 success, 1 an internal error (a bug: the traceback is printed), 2 a user error (one line on
stderr, ``PROG: error: WHAT``, no traceback; argparse's own usage errors also exit 2).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from . import __version__

#: Optional modules -> the extra that installs them (``pip install 'mobjaverse[EXTRA]'``).
MODULE_EXTRAS = {
    "torch": "torch",
    "einops": "torch",
    "safetensors": "torch",
    "yaml": "pipeline",
    "matplotlib": "pipeline",
    "dask": "pipeline",
    "distributed": "pipeline",
    "pxr": "usd",
    "datasets": "publish",
    "huggingface_hub": "publish",
    "duckdb": "publish",
    "polars": "publish",
    "pyrender": "render",
    "OpenGL": "render",
    "imageio": "render",
    "bpy": "blender",
    "PIL": "render",
    "starlette": "review",
    "uvicorn": "review",
    "pygltflib": "torch",
    "fsspec": "storage",
    "s3fs": "storage",
    "gcsfs": "storage",
    "numba": "fast",
    "zstandard": "blend",
    "av": "video",
    "transformers": "video",
    "objaverse": "sources",
    "ufbx": "fbx-reference",
}


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line too (``PROG: error: WHAT (see PROG --help)``), exit 2.

    Subcommand parsers made by ``add_subparsers`` are of the same class, so the whole tree behaves alike.
    """

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):
        """As argparse's, except that an unknown option given where the subcommand is missing is named as
        unknown (argparse reports the missing subcommand first, which hides the typo)."""
        sub = next((a for a in self._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None or not sub.required or sub.dest == argparse.SUPPRESS:
            return super().parse_known_args(args, namespace)
        sub.required = False
        try:
            ns, extras = super().parse_known_args(args, namespace)
        finally:
            sub.required = True
        if getattr(ns, sub.dest, None) is None:
            if extras:
                self.error(f"unrecognized arguments: {' '.join(extras)}")
            self.error(f"the following arguments are required: {sub.metavar or sub.dest}")
        return ns, extras


class UserError(Exception):
    """A mistake in the command's input: reported as one line, exit 2."""


def missing_extra(e: ImportError) -> str | None:
    """``pip install`` advice when ``e`` is a missing optional module (None otherwise)."""
    if "pip install" in str(e):  # the project's own lazy imports already say which extra
        return str(e)
    name = (getattr(e, "name", None) or getattr(e.__cause__, "name", None) or "").split(".")[0]
    extra = MODULE_EXTRAS.get(name)
    if extra is None:
        return None
    return f"the optional module {name!r} is not installed: pip install 'mobjaverse[{extra}]'"


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {v}")
    return v


def _bounded(kind, noun: str, low, high, shown):
    """argparse type: a ``kind`` from ``low`` to ``high``; ``shown(text, value)`` is how the refusal quotes it."""
    span = f"{low} to {high}" if kind is int else f"{low:g} to {high:g}"

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun}") from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"must be {span}, got {shown(text, v)}")
        return v

    return parse


def int_range(low: int, high: int):
    """argparse type: an integer from ``low`` to ``high`` (a bound on what a value makes the command allocate)."""
    return _bounded(int, "an integer", low, high, lambda _text, v: v)


def float_range(low: float, high: float):
    """argparse type: a number from ``low`` to ``high``."""
    return _bounded(float, "a number", low, high, lambda text, _v: text)


def finite_float(text: str) -> float:
    """argparse type: a finite number (of any sign)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def dataset_dir(path: str | Path, table: str | tuple[str, ...] = "clips", what: str = "dataset folder") -> Path | str:
    """``path`` when it is a folder holding shards of ``table`` (or of any of several tables), directly or in
    a stage folder; else a UserError naming the folder and what is missing.

    ``path`` may be a URL (:mod:`mobjaverse.storage`): ``file://`` gives the local Path, a remote URL is checked
    on its store (one listing, nothing downloaded) and returned as the URL string.
    """
    tables = (table,) if isinstance(table, str) else tuple(table)
    from . import storage

    try:
        loc = storage.normalise(path)
    except ValueError as e:  # an unknown scheme, or a file:// URL naming a host
        raise UserError(f"{what} {path}: {e}") from None
    if isinstance(loc, str):
        return _remote_dataset(loc, tables, what)
    p = loc
    if not p.exists():
        raise UserError(f"{what} {p} does not exist")
    if not p.is_dir():
        raise UserError(f"{what} {p} is not a folder")
    direct = any(p.glob("*.parquet"))  # a folder of shards itself, as ShardReader accepts
    if not direct and not any(any(p.glob(f"{t}/*.parquet")) or any(p.glob(f"*/{t}/*.parquet")) for t in tables):
        names = " or ".join(f"{t}/*.parquet" for t in tables)
        raise UserError(f"{what} {p} holds no {' or '.join(tables)} table ({names}): is it the output of ingest?")
    return p


def _remote_dataset(url: str, tables: tuple[str, ...], what: str) -> str:
    from . import storage

    r = storage.Remote.of(url)  # a missing filesystem package: an ImportError naming the extra
    base = r.path.rstrip("/")
    try:
        r.fs.invalidate_cache()
        if not r.fs.isdir(base):
            raise UserError(f"{what} {url} does not exist (no objects under it)")
        patterns = [f"{base}/*.parquet"] + [
            p for t in tables for p in (f"{base}/{t}/*.parquet", f"{base}/*/{t}/*.parquet")
        ]
        found = any(r.fs.glob(p) for p in patterns)
    except UserError:
        raise
    except Exception as e:  # the store unreachable, credentials refused, ...: the store's own words
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise UserError(f"{what} {url}: cannot list it ({type(e).__name__}: {first})") from e
    if not found:
        names = " or ".join(f"{t}/*.parquet" for t in tables)
        raise UserError(f"{what} {url} holds no {' or '.join(tables)} table ({names}): is it the output of ingest?")
    return url


@contextlib.contextmanager
def local_dataset(
    path: str | Path, table: str | tuple[str, ...] = "clips", what: str = "dataset folder", fresh: bool = False
) -> Iterator[Path]:
    """The dataset ``path`` (checked as :func:`dataset_dir` does) as a local folder, for commands that read
    files of it beside its tables (previews, reports, manifests).

    A remote dataset is mirrored into the private per-user cache (``$XDG_CACHE_HOME/mobjaverse/mirror/<digest of
    the URL>``): files missing locally or of another size are fetched, files the store no longer holds are
    removed. With ``fresh``, every file is downloaded into a temporary folder removed afterwards (``verify``: it
    checks the store's bytes, never a cached copy).
    """
    loc = dataset_dir(path, table, what)
    if isinstance(loc, Path):
        yield loc
        return
    from . import storage
    from .tasks.remote import pull_tree

    if fresh:
        with tempfile.TemporaryDirectory(prefix="mobjaverse-dataset-") as d:
            pull_tree(loc, Path(d))
            yield Path(d)
        return
    local = storage.private_cache_dir("mirror", loc)
    pull_tree(loc, local, exact=True)
    yield local


class _Version(argparse.Action):
    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help="print the version and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        sys.stdout.write(f"{parser.prog} {__version__}\n")
        parser.exit(0)


def add_version(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--version", action=_Version)


def add_verbosity(parser: argparse.ArgumentParser, top: bool = False, tolerant: bool = False) -> None:
    """``-v``/``--verbose`` (count) and ``-q``/``--quiet`` (no progress bars; warnings still shown), and on a
    subcommand ``--version`` too (``prog cmd --version`` answers as ``prog --version`` does).

    Added to the top-level parser (``top``) and to every subcommand, so both ``prog -v cmd`` and
    ``prog cmd -v`` work; a subcommand's default does not override the top-level value. ``tolerant`` skips
    an option the parser already defines (a plugin command with its own ``--verbose``).
    """
    default: Any = 0 if top else argparse.SUPPRESS
    options = [
        (("-v", "--verbose"), {"action": "count", "default": default, "help": "more logging (-vv for debug)"}),
        (
            ("-q", "--quiet"),
            {
                "action": "store_true",
                "default": False if top else argparse.SUPPRESS,
                "help": "no progress bars (warnings and errors still shown)",
            },
        ),
    ]
    for flags, kw in options:
        try:
            parser.add_argument(*flags, **kw)
        except argparse.ArgumentError:
            if not tolerant:
                raise
    if not top and "--version" not in parser._option_string_actions:
        add_version(parser)


def add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the result as one JSON document")


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=1, sort_keys=True, default=str) + "\n")


def setup_logging(args: argparse.Namespace) -> None:
    verbose = int(getattr(args, "verbose", 0) or 0)
    level = logging.WARNING - 10 * min(verbose, 2)  # -q hides progress bars; warnings are always shown
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def run(
    prog: str,
    parser: argparse.ArgumentParser,
    argv: list[str] | None,
    call: Callable[[argparse.Namespace], int] | None = None,
    parse: Callable[[list[str] | None], argparse.Namespace] | None = None,
) -> int:
    """Parse ``argv`` (with ``parse`` when given), set up logging, run the command and map user errors to one
    line and exit 2."""
    args = parse(argv) if parse is not None else parser.parse_args(argv)
    setup_logging(args)
    try:
        rc = call(args) if call is not None else args.func(args)
        return int(rc or 0)
    except UserError as e:
        return error(prog, str(e))
    except ImportError as e:
        hint = missing_extra(e)
        if hint is None:
            raise
        logging.getLogger(prog).debug("import failed", exc_info=True)
        return error(prog, hint)
    except (FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError) as e:
        logging.getLogger(prog).debug("file error", exc_info=True)
        return error(
            prog,
            str(e)
            if not getattr(e, "filename", None) or str(e.filename) in str(e)
            else f"{e.filename}: {e.strerror or e}",
        )
    except OSError as e:
        import errno

        if e.errno not in (errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EACCES):
            raise
        logging.getLogger(prog).debug("file system error", exc_info=True)
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        return error(prog, f"{where}{e.strerror or e} (what was committed is kept; rerun to resume)")
    except (ValueError, KeyError, IndexError) as e:
        logging.getLogger(prog).debug("input error", exc_info=True)
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        return error(prog, str(msg))


def error(prog: str, message: str) -> int:
    """Print ``PROG: error: MESSAGE`` (one line) on stderr and return 2."""
    line = " ".join(str(message).split())
    sys.stderr.write(f"{prog}: error: {line}\n")
    return 2

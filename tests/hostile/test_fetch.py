"""``mobjaverse fetch`` on a hostile manifest: local rows that reach outside the manifest's folder (absolute
paths, ``file://`` URLs, ``..``, symbolic links), remote rows that redirect to ``file://``, bodies shorter than
their length, rows the schema does not allow, ``github`` rows with local paths, and bodies that never end.

Every row gets its own status; no byte of the canary planted outside the manifest's folder reaches the raw
folder, and no message tells its digest."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mobjaverse.readers.base import Limits
from mobjaverse.sources.manifest import read_manifest, write_manifest

from . import hostile_http as h

pytest.importorskip("aiohttp", reason="fetching over HTTP needs the storage extra")

REPO = Path(__file__).resolve().parents[2]
CANARY = b"canary: never copied, never digested " * 64
GOOD = b"a file inside the manifest's folder\n" * 16


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _fetch_cli(manifest: Path, raw: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", "import sys; from mobjaverse.cli import main; sys.exit(main())"]
    cmd += ["fetch", str(manifest), "--out", str(raw), "--workers", "2", "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "NO_PROXY": "127.0.0.1", "no_proxy": "127.0.0.1"}
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120, env=env)


def test_one_hostile_manifest_one_status_per_row(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    canary = outside / "secret.bin"
    canary.write_bytes(CANARY)
    folder = tmp_path / "manifest"
    folder.mkdir()
    (folder / "good.bin").write_bytes(GOOD)
    (folder / "link.bin").symlink_to(canary)
    (folder / "linkdir").symlink_to(outside, target_is_directory=True)
    with h.HostileServer(
        {
            "/to-file.bin": h.redirect(canary.as_uri()),
            "/short.bin": h.short_body(b"0123456789", 100_000),
            "/fine.bin": h.body(GOOD, "application/octet-stream"),
        }
    ) as server:
        rows = {
            "absolute": {"path": str(canary), "sha256": _sha(CANARY)},
            "file_url": {"path": canary.as_uri(), "sha256": _sha(CANARY)},
            "dotdot": {"path": "../outside/secret.bin", "sha256": _sha(CANARY)},
            "symlink": {"path": "link.bin"},
            "symlinked_dir": {"path": "linkdir/secret.bin"},
            "wrong_sha_outside": {"path": str(canary), "sha256": "0" * 64},
            "wrong_sha_inside": {"path": "good.bin", "sha256": "1" * 64},
            "good": {"path": "good.bin", "sha256": _sha(GOOD)},
            "github_file_url": {"path": (folder / "good.bin").as_uri(), "sha256": _sha(GOOD), "source": "github"},
            "github_outside": {"path": canary.as_uri(), "source": "github", "file_type": "bin"},
            "redirect_to_file": {"path": server.url("/to-file.bin"), "file_type": "bin"},
            "short_body": {"path": server.url("/short.bin"), "file_type": "bin"},
            "bad_sha": {"path": server.url("/fine.bin"), "sha256": "../../etc/passwd"},
            "bad_type": {"path": server.url("/fine.bin"), "file_type": "../../x"},
            "remote_ok": {"path": server.url("/fine.bin"), "sha256": _sha(GOOD)},
        }
        manifest = folder / "m.parquet"
        write_manifest(manifest, [{"licence": "CC0", "source": "web", **r, "source_url": k} for k, r in rows.items()])
        p = _fetch_cli(manifest, tmp_path / "raw")
    assert p.returncode == 0, p.stderr[-3000:]
    got = {r["source_url"]: r for r in read_manifest(tmp_path / "raw" / "manifest.parquet")}
    status = {k: r["fetch_status"] for k, r in got.items()}
    assert status.pop("redirect_to_file") in ("error", "missing")  # the HTTP client does not follow it
    assert status == {
        "absolute": "refused",
        "file_url": "refused",
        "dotdot": "refused",
        "symlink": "refused",
        "symlinked_dir": "refused",
        "wrong_sha_outside": "refused",
        "wrong_sha_inside": "checksum_mismatch",
        "good": "ok",
        "github_file_url": "ok",
        "github_outside": "refused",
        "short_body": "error",
        "bad_sha": "refused",
        "bad_type": "refused",
        "remote_ok": "ok",
    }, {k: (r["fetch_status"], r["fetch_message"]) for k, r in got.items()}
    for k in ("absolute", "file_url", "dotdot", "symlink", "symlinked_dir", "github_outside"):
        assert "uri_escape" in got[k]["fetch_message"], (k, got[k]["fetch_message"])
    messages = " ".join(str(r["fetch_message"]) for r in got.values())
    assert _sha(CANARY) not in messages
    assert _sha(GOOD) not in str(got["wrong_sha_inside"]["fetch_message"])  # a local file's digest is not told
    for f in (tmp_path / "raw").rglob("*"):
        if f.is_file():
            assert CANARY[:32] not in f.read_bytes(), f"canary bytes in {f}"
    assert (tmp_path / "raw" / got["good"]["path"]).read_bytes() == GOOD


@pytest.mark.parametrize(
    "behaviour",
    [
        pytest.param(lambda: h.endless(chunked=True), id="chunked"),
        pytest.param(lambda: h.endless(chunked=False), id="no-length"),
    ],
)
def test_unsized_bodies_are_cut_at_the_limit_as_they_stream(tmp_path, behaviour):
    """A body the server does not size is cut at ``Limits.max_file_bytes``, not downloaded whole first."""
    from mobjaverse.sources.fetch import fetch

    limit = 4 << 20
    with h.HostileServer({"/big.bin": behaviour()}) as server:
        manifest = tmp_path / "m.parquet"
        write_manifest(manifest, [{"path": server.url("/big.bin"), "file_type": "bin", "source": "web"}])
        counts = fetch(manifest, tmp_path / "raw", progress=False, limits=Limits(max_file_bytes=limit))
    (row,) = read_manifest(tmp_path / "raw" / "manifest.parquet")
    assert dict(counts) == {"refused": 1} and row["fetch_message"].startswith("too_large"), row
    left = [f for f in (tmp_path / "raw").rglob("*") if f.is_file() and f.stat().st_size > limit]
    assert not left, left


def test_a_link_in_a_downloaded_repository_is_not_followed(tmp_path):
    """The objaverse package hands fetch files of repositories it cloned; a file there that is a symbolic link
    (to anywhere on this machine) is refused, not copied."""
    from mobjaverse.readers.base import DEFAULT_LIMITS
    from mobjaverse.sources.fetch import STATUS_DIR, _found

    canary = tmp_path / "secret.bin"
    canary.write_bytes(CANARY)
    clone = tmp_path / "clone"
    clone.mkdir()
    (clone / "model.glb").symlink_to(canary)
    raw = tmp_path / "raw"
    (raw / STATUS_DIR).mkdir(parents=True)
    ident = "https://github.com/someone/repo/blob/abc/model.glb"
    target = raw / "files" / f"{_sha(CANARY)}.glb"
    _found(str(raw), {ident: str(target)}, DEFAULT_LIMITS, str(clone / "model.glb"), ident, _sha(CANARY), {})
    status = (raw / STATUS_DIR / f"{target.name}.json").read_text()
    assert "refused" in status and "symbolic link" in status
    assert not target.exists()


def test_a_large_file_from_a_server_without_range_requests(tmp_path):
    """Streaming with a cap reads start to end: a server that ignores ``Range`` (most simple ones) still serves
    a file larger than one of fsspec's blocks."""
    from mobjaverse.sources.fetch import fetch

    data = os.urandom(12 << 20)
    with h.HostileServer({"/big.bin": h.body(data, "application/octet-stream")}) as server:
        manifest = tmp_path / "m.parquet"
        write_manifest(manifest, [{"path": server.url("/big.bin"), "sha256": _sha(data), "source": "web"}])
        counts = fetch(manifest, tmp_path / "raw", progress=False)
    assert dict(counts) == {"ok": 1}, read_manifest(tmp_path / "raw" / "manifest.parquet")
    (row,) = read_manifest(tmp_path / "raw" / "manifest.parquet")
    assert (tmp_path / "raw" / row["path"]).read_bytes() == data

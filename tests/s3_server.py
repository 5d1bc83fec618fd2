"""A real S3 protocol server for tests: moto's server mode on 127.0.0.1 (a free port), started per module."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from tests.local_servers import environ, free_port, wait_for_port

CREDS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}


@pytest.fixture(scope="session")
def s3(tmp_path_factory):
    """A moto S3 server on 127.0.0.1 for the session; yields an s3fs filesystem talking to it.

    fsspec caches filesystem instances by their arguments, and the endpoint comes from the environment, so
    the cache is cleared when the server starts and when it stops (no instance keeps a dead endpoint).
    """
    pytest.importorskip("moto")
    s3fs = pytest.importorskip("s3fs")
    port = free_port()
    log = open(tmp_path_factory.mktemp("moto") / "server.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    with environ(**CREDS, AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}"):
        try:
            wait_for_port(port, proc, "moto server")
            s3fs.S3FileSystem.clear_instance_cache()
            fs = s3fs.S3FileSystem(anon=False)
            for b in ("mjv-in", "mjv-out"):
                fs.mkdir(b)
            yield fs
        finally:
            s3fs.S3FileSystem.clear_instance_cache()
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            log.close()


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """Private caches and staging folders under the test's own folder."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))

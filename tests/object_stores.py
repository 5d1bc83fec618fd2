"""Local stand-ins for Google Cloud Storage and the Hugging Face Hub, on 127.0.0.1, for the gs:// and hf:// tests.

- ``gcs``: the ``gcp-storage-emulator`` package's server (the GCS JSON API, in memory) in a subprocess on a free
  port; gcsfs reaches it through ``STORAGE_EMULATOR_HOST``, anonymously (``FSSPEC_GS_TOKEN=anon``, so no
  credential lookup ever leaves the machine), with gcsfs's plain filesystem (its experimental bucket-type probe
  speaks gRPC, which the emulator does not).
- ``hf_hub``: :class:`tests.publish.fake_hub.FakeHub` (upload and read routes) in a thread; ``HfFileSystem``
  reaches it through ``HF_ENDPOINT`` and fsspec's ``hf`` defaults, with a fake token.

Both set the environment for the session, so worker processes started by the tests find the same servers, and
clear fsspec's cached filesystem instances when they start and stop.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from contextlib import contextmanager

import pytest

from tests.local_servers import environ, free_port, wait_for_port


@contextmanager
def _fsspec_defaults(protocols, **kwargs):
    import fsspec.config

    saved = {p: fsspec.config.conf.get(p) for p in protocols}
    for p in protocols:
        fsspec.config.conf[p] = dict(kwargs)
    try:
        yield
    finally:
        for p, v in saved.items():
            if v is None:
                fsspec.config.conf.pop(p, None)
            else:
                fsspec.config.conf[p] = v


@pytest.fixture(scope="session")
def gcs(tmp_path_factory):
    """A GCS emulator on 127.0.0.1 with buckets ``mjv-in`` and ``mjv-out``; yields a gcsfs filesystem on it."""
    pytest.importorskip("gcp_storage_emulator")
    with environ(GCSFS_EXPERIMENTAL_ZB_HNS_SUPPORT="false"):
        gcsfs = pytest.importorskip("gcsfs")
    import fsspec

    port = free_port()
    log = open(tmp_path_factory.mktemp("gcs") / "server.log", "wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcp_storage_emulator",
            "start",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--in-memory",
            "-q",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    env = {
        "STORAGE_EMULATOR_HOST": f"http://127.0.0.1:{port}",
        "GCSFS_EXPERIMENTAL_ZB_HNS_SUPPORT": "false",
        "FSSPEC_GS_TOKEN": "anon",
        "FSSPEC_GCS_TOKEN": "anon",
    }
    plain = gcsfs.core.GCSFileSystem  # not the experimental subclass an earlier import may have chosen
    try:
        with environ(**env), _fsspec_defaults(("gs", "gcs"), token="anon"):
            wait_for_port(port, proc, "the GCS emulator")
            for p in ("gs", "gcs"):
                fsspec.register_implementation(p, plain, clobber=True)
            plain.clear_instance_cache()
            fs = plain(token="anon")
            for b in ("mjv-in", "mjv-out"):
                fs.mkdir(b)
            yield fs
    finally:
        import gcsfs.core

        gcsfs.core.GCSFileSystem.clear_instance_cache()
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        log.close()


@pytest.fixture(scope="session")
def hf_hub(tmp_path_factory):
    """A fake Hub on 127.0.0.1 with dataset repositories ``me/in`` and ``me/out``; yields the FakeHub."""
    pytest.importorskip("huggingface_hub")
    from huggingface_hub import HfFileSystem

    from tests.publish.fake_hub import FakeHub

    home = tmp_path_factory.mktemp("hf-home")
    with FakeHub(max_requests=50_000) as hub:
        for repo in ("me/in", "me/out"):
            hub.repos[repo] = {"type": "dataset"}
            hub.files[repo] = {}
        env = {
            "HF_ENDPOINT": hub.url,
            "HF_TOKEN": "hf_fake",
            "HF_HOME": str(home),
            "HF_HUB_DISABLE_TELEMETRY": "1",
            "HF_HUB_OFFLINE": "0",
            "FSSPEC_HF_ENDPOINT": hub.url,
        }
        # in this process huggingface_hub has read HF_ENDPOINT already: the filesystem gets the endpoint from
        # fsspec's defaults (new processes read the environment)
        try:
            with environ(**env), _fsspec_defaults(("hf",), endpoint=hub.url):
                HfFileSystem.clear_instance_cache()
                yield hub
        finally:
            HfFileSystem.clear_instance_cache()

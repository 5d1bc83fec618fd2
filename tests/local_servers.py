"""What the tests' local servers share: a free port on 127.0.0.1, waiting for one to listen, and environment
variables set for a while."""

from __future__ import annotations

import os
import socket
import subprocess
import time
from contextlib import contextmanager


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, proc: subprocess.Popen | None = None, what: str = "server") -> None:
    t0 = time.monotonic()
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() - t0 > 60 or (proc is not None and proc.poll() is not None):
                raise RuntimeError(f"{what} did not start") from None
            time.sleep(0.2)


@contextmanager
def environ(**values):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

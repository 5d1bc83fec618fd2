"""Fixtures of the review app tests: generated datasets, a real server process on 127.0.0.1, headless Chromium."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from mobjaverse.synthetic.defects import make_dataset
from tests.browser_helpers import launch_chromium
from tests.browser_helpers import output_dir as browser_output_dir

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def output_dir() -> Path:
    """Screenshots and figures for a person to look at: ``test-output/review/`` (ignored by git)."""
    return browser_output_dir("review")


@pytest.fixture
def dataset(tmp_path) -> Path:
    root = tmp_path / "ds"
    make_dataset(root, num_clips=12, num_joints=10, num_frames=40, seed=3, defects=False)
    return root


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m mobjaverse_pipelines.review DATASET`` in a child process, bound to 127.0.0.1."""

    def __init__(self, dataset: Path, log: Path, *args: str):
        self.dataset, self.log, self.args = dataset, log, args
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 30.0) -> Server:
        env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        cmd = [
            sys.executable,
            "-m",
            "mobjaverse_pipelines.review",
            str(self.dataset),
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            *self.args,
        ]
        self._out = open(self.log, "ab")
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._out, stderr=subprocess.STDOUT, cwd=ROOT)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:  # bounded wait for the port to answer
            if self.proc.poll() is not None:
                raise RuntimeError(f"review server exited with {self.proc.returncode}: {self.log.read_text()}")
            try:
                urllib.request.urlopen(self.url + "/login", timeout=2).read()
                return self
            except OSError:
                time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"review server did not answer in {timeout} s: {self.log.read_text()}")

    def kill(self) -> None:
        """SIGKILL: no shutdown handler runs."""
        assert self.proc is not None
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self._out.close()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        if hasattr(self, "_out") and not self._out.closed:
            self._out.close()


@pytest.fixture
def server_factory(tmp_path):
    servers: list[Server] = []

    def make(dataset: Path, *args: str) -> Server:
        s = Server(dataset, tmp_path / f"server{len(servers)}.log", *args)
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop()


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium driven by Playwright (its own browser download is never used)."""
    yield from launch_chromium()

"""The Workbench backend: Blender's Workbench engine in a worker process of the Blender environment.

The posed vertices, faces, UVs, texture and cameras are handed to ``workbench_worker.py`` (run by
``.venv-blender``'s python, found like the Blender readers' workers: ``$MOBJAVERSE_BLENDER_PYTHON`` or
``.venv-blender`` at the repo root) as one ``.npz`` per clip; it answers with RGBA PNGs, from which the
colour (over the background colour) and the silhouette (alpha) come. Workbench gives no depth here: with
``depth=True`` the depth is 1.0 on the silhouette and 0 elsewhere (a mask, not distances), documented as
such. One worker is started per backend and reused for every clip; a worker that dies or overruns
``timeout_s`` is killed and replaced, and the clip is tried once more before it fails with a clear error.
"""

from __future__ import annotations

import json
import logging
import os
import select
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from .cameras import Camera
from .posing import Geometry
from .renderer import Backend, RenderOptions

log = logging.getLogger(__name__)

WORKER = Path(__file__).with_name("workbench_worker.py")
STARTUP_TIMEOUT_S = 120.0


class WorkbenchError(RuntimeError):
    pass


class WorkbenchBackend(Backend):
    """Blender Workbench through one long-lived worker process."""

    name = "workbench"

    def __init__(self, python: str | os.PathLike | None = None, timeout_s: float = 300.0):
        from ..readers.blender.pool import INSTALL_HINT, blender_python

        self.python = Path(python) if python else blender_python()
        if self.python is None:
            raise ImportError(f"the workbench render backend needs the Blender environment: {INSTALL_HINT}")
        self.timeout_s = timeout_s
        self.tmp = Path(tempfile.mkdtemp(prefix="mobjaverse-workbench-"))
        self.log_path = self.tmp / "blender.log"
        self.proc: subprocess.Popen | None = None
        self._buf = b""
        self._seq = 0

    # -- the worker process ------------------------------------------------------------------------
    def _start(self) -> None:
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [str(self.python), str(WORKER)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            start_new_session=True,
        )
        self._buf = b""
        msg = self._read(STARTUP_TIMEOUT_S)
        if not msg or not msg.get("ready"):
            self._kill()
            raise WorkbenchError(f"Blender render worker failed to start (log: {self.log_path})")

    def _read(self, timeout_s: float) -> dict | None:
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], min(0.2, left))
            if ready:
                chunk = os.read(fd, 1 << 16)
                if not chunk:
                    return None
                self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        try:
            return json.loads(line)
        except ValueError:
            return None

    def _kill(self) -> None:
        if self.proc is not None:
            try:
                os.killpg(self.proc.pid, 9)
            except (ProcessLookupError, PermissionError):
                pass
            self.proc.wait()
            self.proc = None
            self._log.close()

    # -- drawing -------------------------------------------------------------------------------------
    def draw(self, geometry: Geometry, cameras: list[Camera], options: RenderOptions):
        try:
            return self._draw(geometry, cameras, options)
        except WorkbenchError as e:
            if self.proc is not None:  # the worker answered an error: it is not a crash, do not retry
                raise
            log.warning("Blender render worker died (%s); retrying once with a new worker", e)
            return self._draw(geometry, cameras, options)

    def _draw(self, geometry: Geometry, cameras: list[Camera], options: RenderOptions):
        from PIL import Image

        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self._seq += 1
        job_dir = self.tmp / f"job{self._seq}"
        job_dir.mkdir()
        size = options.size
        cam0 = cameras[0]
        arrays = {
            "vertices": geometry.vertices,
            "faces": geometry.faces,
            "poses": np.stack([c.pose for c in cameras]),
            "focal_mm": np.float64(cam0.focal_px * options.sensor_mm / size),
            "sensor_mm": np.float64(options.sensor_mm),
            "size": np.int64(size),
            "clip": np.array([cam0.znear, cam0.zfar]),
            "color": np.array(options.base_color),
        }
        if geometry.textured:
            arrays["uvs"], arrays["texture"] = geometry.uvs, geometry.texture
        np.savez(job_dir / "job.npz", **arrays)
        try:
            self.proc.stdin.write(
                (json.dumps({"seq": self._seq, "job": str(job_dir / "job.npz"), "out": str(job_dir)}) + "\n").encode()
            )
            self.proc.stdin.flush()
            msg = self._read(self.timeout_s)
            if msg is None:
                self._kill()
                raise WorkbenchError(
                    f"Blender render worker died or timed out after {self.timeout_s} s (log: {self.log_path})"
                )
            if not msg.get("ok"):
                raise WorkbenchError(f"Workbench render failed: {msg.get('message')}")
            k, m = len(cameras), len(geometry.frames)
            rgb = np.empty((k, m, size, size, 3), np.uint8)
            mask = np.empty((k, m, size, size), bool)
            bg = np.asarray(options.background, np.float32) * 255
            for v in range(k):
                for i in range(m):
                    with Image.open(job_dir / f"v{v}_f{i}.png") as im:
                        rgba = np.asarray(im.convert("RGBA"), np.float32)
                    a = rgba[..., 3:] / 255.0
                    rgb[v, i] = np.clip(rgba[..., :3] * a + bg * (1 - a) + 0.5, 0, 255).astype(np.uint8)
                    mask[v, i] = a[..., 0] > 0.5
        finally:
            shutil.rmtree(job_dir, ignore_errors=True)
        return rgb, mask.astype(np.float32)

    def close(self) -> None:
        if self.proc is not None:
            try:
                self.proc.stdin.write(b'{"cmd": "quit"}\n')
                self.proc.stdin.close()
                self.proc.wait(timeout=10)
                self.proc = None
                self._log.close()
            except (OSError, subprocess.TimeoutExpired, ValueError):
                self._kill()
        shutil.rmtree(self.tmp, ignore_errors=True)

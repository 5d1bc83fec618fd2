"""FBX export: a clip (and its skinned mesh) as a binary FBX through Blender's exporter, in a worker process.

The clip is first written as this project's glTF (:func:`mobjaverse.writers.gltf.write_gltf`, validated by the
Khronos validator in the tests), then :mod:`mobjaverse.writers.fbx_worker` imports it in the Blender
environment's python (``.venv-blender``, found as the Blender readers find it) and writes FBX 7.4 binary: the
armature, the skinned mesh with its material and embedded texture, and one take baked on every frame of the
clip at its frame rate, in metres with Y up. The worker gets a time limit; its output goes to a log beside
the file while it runs and is named in any error.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import tempfile
from pathlib import Path

from ..data import Asset, Clip

log = logging.getLogger(__name__)

WORKER = Path(__file__).with_name("fbx_worker.py")


class FbxExportError(RuntimeError):
    """Blender could not write the FBX file (the message names the log)."""


def write_fbx(clip: Clip, path: str | os.PathLike, asset: Asset | None = None, timeout_s: float = 300.0) -> Path:
    """Write ``clip`` (with ``asset``'s skinned mesh when given) to ``path`` as a binary FBX.

    Raises:
        FbxExportError: the Blender environment is missing (the message says how to install it), Blender
            failed or it ran past ``timeout_s``.
    """
    from ..readers.blender.pool import INSTALL_HINT, blender_python
    from .gltf import write_gltf

    python = blender_python()
    path = Path(path)
    if python is None:
        raise FbxExportError(f"{path}: FBX export needs the Blender environment: {INSTALL_HINT}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mobjaverse-fbx-") as tmp:
        glb = write_gltf(clip, Path(tmp) / "clip.glb", asset=asset)
        part = path.with_name(f".{path.name}.partial.fbx")
        job = Path(tmp) / "job.json"
        job.write_text(
            json.dumps(
                {
                    "glb": str(glb),
                    "out": str(part),
                    "fps": clip.motion.fps,
                    "frames": clip.motion.num_frames,
                    "name": clip.clip_name,
                }
            )
        )
        log_path = Path(tmp) / "blender.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
        try:
            with open(log_path, "wb") as lg:
                proc = subprocess.run(
                    [str(python), str(WORKER), str(job)],
                    stdout=subprocess.PIPE,
                    stderr=lg,
                    timeout=timeout_s,
                    env=env,
                    cwd=tmp,
                )
        except subprocess.TimeoutExpired:
            part.unlink(missing_ok=True)
            raise FbxExportError(f"{path}: Blender's FBX export ran past {timeout_s:.0f} s") from None
        lines = proc.stdout.decode(errors="replace").strip().splitlines()
        try:
            answer = json.loads(lines[-1]) if lines else {}
        except ValueError:
            answer = {}
        if not answer.get("ok") or not part.is_file():
            tail = log_path.read_text(errors="replace").strip().splitlines()[-3:]
            part.unlink(missing_ok=True)
            why = answer.get("message") or " | ".join(tail) or f"exit status {proc.returncode}"
            raise FbxExportError(f"{path}: Blender's FBX export failed: {why}")
        os.replace(part, path)
    return path

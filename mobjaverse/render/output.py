"""Files of one rendered clip: frames, a contact sheet and a preview video, each written atomically.

Layout under ``out/<clip folder>/`` (the clip id with ``/`` as ``__``):

* ``frames/v{k}_f{frame:05d}.png`` (and ``depth_v{k}_f{frame:05d}.npy``, ``mask_v{k}_f{frame:05d}.png`` on request);
* ``contact_sheet.png``: one row per view, one column per frame;
* ``preview.mp4`` (H.264 through imageio-ffmpeg) or ``preview.gif``: the K views side by side, played at the
  clip's speed (the M frames span the clip's duration);
* ``render.json``: cameras, frames, backend, what was drawn.
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from .renderer import RenderResult

log = logging.getLogger(__name__)


def clip_folder(clip_id: str) -> str:
    """A file-system safe folder name for a clip id (``asset/0001`` -> ``asset__0001``)."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in clip_id.replace("/", "__"))
    return safe.lstrip(".") or "clip"


_TMP = re.compile(r"^\..+\.tmp(\d+)(\.[^.]*)?$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_dead_tmp(folder: Path) -> int:
    """Remove the temporary files in ``folder`` that a killed writer left (its process is gone); a writer still
    running (another process rendering the same clip) keeps its own. Returns how many were removed."""
    n = 0
    if not folder.is_dir():
        return 0
    for p in folder.iterdir():
        m = _TMP.match(p.name)
        if m and p.is_file() and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
            p.unlink(missing_ok=True)
            n += 1
    return n


def _atomic(path: Path, write) -> Path:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def save_png(path: Path, image: np.ndarray) -> Path:
    from PIL import Image

    return _atomic(Path(path), lambda p: Image.fromarray(image).save(p, format="PNG"))


#: The white border around and between a contact sheet's tiles, in pixels (the browse site finds tiles by it).
SHEET_PAD = 2


def contact_sheet(rgb: np.ndarray, pad: int = SHEET_PAD, max_side: int | None = None) -> np.ndarray:
    """``(K, M, S, S, 3)`` images as one ``(K rows, M columns)`` sheet, padded in white.

    ``max_side`` shrinks each tile (by an integer stride) so that the sheet's long side stays near it.
    """
    k, m, s = rgb.shape[0], rgb.shape[1], rgb.shape[2]
    step = 1
    if max_side:
        step = max(1, int(np.ceil(max(k, m) * s / max_side)))
    tiles = rgb[:, :, ::step, ::step]
    ts = tiles.shape[2]
    sheet = np.full((k * (ts + pad) + pad, m * (ts + pad) + pad, 3), 255, np.uint8)
    for i in range(k):
        for j in range(m):
            y, x = pad + i * (ts + pad), pad + j * (ts + pad)
            sheet[y : y + ts, x : x + ts] = tiles[i, j]
    return sheet


def preview_frames(rgb: np.ndarray) -> np.ndarray:
    """``(M, S, K*S, 3)``: per frame, the K views side by side."""
    k, m = rgb.shape[:2]
    return np.concatenate([rgb[v] for v in range(k)], axis=2) if k else rgb.reshape((m, 0, 0, 3))


def write_video(path: Path, frames: np.ndarray, fps: float) -> Path:
    """MP4 (H.264, imageio-ffmpeg) when ``path`` ends in ``.mp4``, else an animated GIF (Pillow)."""
    path = Path(path)
    if path.suffix == ".mp4":
        try:
            import imageio.v2 as iio
        except ImportError as e:
            raise ImportError("MP4 previews need the 'render' extra (imageio, imageio-ffmpeg)") from e

        def write(p):
            with iio.get_writer(
                p,
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec="libx264",
                pixelformat="yuv420p",
                macro_block_size=2,
                ffmpeg_log_level="error",
            ) as w:
                for f in frames:
                    w.append_data(f)

        return _atomic(path, write)
    from PIL import Image

    ims = [Image.fromarray(f) for f in frames]
    ms = max(20, int(round(1000 / max(fps, 1e-3))))
    return _atomic(
        path, lambda p: ims[0].save(p, format="GIF", save_all=True, append_images=ims[1:], duration=ms, loop=0)
    )


def preview_fps(result: RenderResult) -> float:
    """Frame rate at which the M rendered frames last as long as the clip (at least 1)."""
    n = int(result.meta.get("num_frames", len(result.frames)))
    return max(1.0, result.fps * len(result.frames) / max(n, 1))


def write_outputs(
    result: RenderResult,
    out: str | os.PathLike,
    frames: bool = True,
    sheet: bool = True,
    video: str | None = "mp4",
    sheet_side: int | None = 2048,
) -> dict[str, Any]:
    """Write the files of ``result`` under ``out/<clip folder>``; returns ``{"dir", "sheet", "preview", ...}``."""
    folder = Path(out) / clip_folder(result.clip_id)
    folder.mkdir(parents=True, exist_ok=True)
    for d in (folder, folder / "frames"):  # what a writer killed mid-file left (a pipeline killed and resumed)
        remove_dead_tmp(d)
    written: dict[str, Any] = {"dir": str(folder)}
    k, m = result.rgb.shape[:2]
    if frames:
        fd = folder / "frames"
        fd.mkdir(exist_ok=True)
        for v in range(k):
            for i, f in enumerate(result.frames):
                save_png(fd / f"v{v}_f{int(f):05d}.png", result.rgb[v, i])
                if result.depth is not None:
                    _atomic(fd / f"depth_v{v}_f{int(f):05d}.npy", lambda p, d=result.depth[v, i]: np.save(p, d))
                if result.mask is not None:
                    save_png(fd / f"mask_v{v}_f{int(f):05d}.png", (result.mask[v, i] * 255).astype(np.uint8))
        written["frames"] = str(fd)
    if sheet:
        written["sheet"] = str(save_png(folder / "contact_sheet.png", contact_sheet(result.rgb, max_side=sheet_side)))
    if video:
        ext = ".mp4" if video == "mp4" else ".gif"
        try:
            written["preview"] = str(
                write_video(folder / f"preview{ext}", preview_frames(result.rgb), preview_fps(result))
            )
        except (ImportError, OSError, RuntimeError) as e:  # no ffmpeg: fall back to a GIF
            if ext == ".gif":
                raise
            log.warning("%s: MP4 preview failed (%s); writing a GIF", result.clip_id, e)
            written["preview"] = str(
                write_video(folder / "preview.gif", preview_frames(result.rgb), preview_fps(result))
            )
    info = {
        "clip_id": result.clip_id,
        "backend": result.backend,
        "kind": result.kind,
        "textured": result.textured,
        "frames": [int(f) for f in result.frames],
        "size": int(result.rgb.shape[2]),
        "cameras": [
            {
                "pose": c.pose.tolist(),
                "focal_px": c.focal_px,
                "azimuth_deg": c.azimuth_deg,
                "elevation_deg": c.elevation_deg,
                "znear": c.znear,
                "zfar": c.zfar,
            }
            for c in result.cameras
        ],
        "files": {k2: v2 for k2, v2 in written.items() if k2 != "dir"},
    }
    _atomic(folder / "render.json", lambda p: p.write_text(json.dumps(info, indent=1)))
    written["info"] = str(folder / "render.json")
    return written

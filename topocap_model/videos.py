"""Synthetic training videos (``topocap render-videos``): curated clips rendered under random cameras and colours.

Every clip of a dataset folder is rendered with the project's renderer (:mod:`mobjaverse.render`: the
asset's skinned mesh when the asset table has it, else bone capsules) from one random camera per clip and
video: azimuth all round, elevation, distance and focal length drawn from ranges, and a random background
and base colour (the renderer's lighting is its default head light set-up; it exposes no lighting
parameters). Every frame of the clip is rendered (up to ``max_frames`` from the first), so a video frame
lines up with a motion frame. The camera (intrinsics and camera-to-world pose, model space) and the draw
(seed, colours, backend, what was drawn) are recorded with the frames. ``VideoSettings.capsule_radius``,
``supersample`` and ``fill`` (``--capsule-radius``, ``--supersample``, ``--fill``) change how the frames look:
thicker bone capsules, anti-aliasing, and a distance set from the lens so that the clip fills a given part of
the frame.

Output: the ``videos`` table (``mobjaverse_schemas.VIDEO_SCHEMA``) next to the clip table, frames PNG-encoded,
written on the task framework (:mod:`topocap_model.table_tasks`): tasks of ``clips_per_shard`` clips, each
committed atomically with a completion marker, under a plan of every option above and of the clip and asset
tables' checksums. A rerun resumes; one with other options or on another input is refused unless
``overwrite``, which replaces the table once the new one is complete. A clip that fails to render is logged and
counted, never fatal.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .table_tasks import TableStage, TableTask, build_table, make_tasks, shard_identity

if TYPE_CHECKING:
    from mobjaverse.tasks import TaskSink

log = logging.getLogger(__name__)


@dataclass
class VideoSettings:
    size: int = 128  # square frames, pixels
    videos_per_clip: int = 1  # each under its own random camera
    max_frames: int = 256  # frames rendered from each clip's first
    elevation_deg: tuple[float, float] = (-5.0, 35.0)
    distance: tuple[float, float] = (2.2, 3.8)  # the renderer's fitted-distance factor
    focal_mm: tuple[float, float] = (24.0, 50.0)
    seed: int = 0
    image_format: str = "png"  # png or jpeg
    # Bone capsules' radius in rest extents of the skeleton (None: the renderer's, 2.5 %, and a single joint's); a
    # clip whose asset has a skinned mesh is drawn with its mesh and ignores it.
    capsule_radius: float | None = None
    # Render at ``supersample`` times the size and average each block of pixels (anti-aliasing: a thin limb
    # becomes a faint continuous line instead of a dotted one); the stored frames and camera are at ``size``.
    supersample: int = 1
    # Framing: when set, each video's distance is not drawn from ``distance`` but set from its lens so that the
    # clip's bounding sphere spans a fraction drawn from ``fill`` of the frame's height (1: it just fits, so no
    # part of the clip leaves the frame); ``distance`` draws it independently of the lens (fractions of about
    # 0.35-1.25 with the defaults).
    fill: tuple[float, float] | None = None

    def __post_init__(self):
        if self.supersample < 1:
            raise ValueError(f"supersample must be at least 1, got {self.supersample}")
        if self.capsule_radius is not None and not self.capsule_radius > 0:
            raise ValueError(f"capsule_radius must be positive, got {self.capsule_radius}")
        if self.fill is not None and not 0 < self.fill[0] <= self.fill[1]:
            raise ValueError(f"fill must be a range (lo, hi) with 0 < lo <= hi, got {self.fill}")


@dataclass
class RenderSummary:
    written: int = 0
    skipped_tasks: int = 0
    failed: dict[str, str] = field(default_factory=dict)


def add_look_arguments(parser) -> None:
    """The command-line options of :class:`VideoSettings`' look of the frames (``topocap render-videos`` and
    ``flow_results``); :func:`look_fields` reads them back."""
    parser.add_argument(
        "--capsule-radius",
        type=float,
        metavar="EXTENTS",
        help="bone capsules' radius in rest extents (default: the renderer's 0.025)",
    )
    parser.add_argument(
        "--supersample",
        type=int,
        default=1,
        metavar="K",
        help="render K times larger and average K x K pixels (anti-aliasing; default 1)",
    )
    parser.add_argument(
        "--fill",
        type=float,
        nargs=2,
        metavar=("LO", "HI"),
        help="frame each video so that the clip spans a fraction in [LO, HI] of its height "
        "(distance from the lens; default: distance drawn apart from the lens)",
    )


def look_fields(args) -> dict:
    """The :class:`VideoSettings` fields given by :func:`add_look_arguments`' options."""
    return {
        "capsule_radius": args.capsule_radius,
        "supersample": args.supersample,
        "fill": None if args.fill is None else tuple(args.fill),
    }


def random_view(settings: VideoSettings, clip_position: int, video: int):
    """Render options and colours of one video, drawn from ``(seed, clip position, video index)``."""
    from mobjaverse.render import RenderOptions

    rng = np.random.default_rng([settings.seed, clip_position, video])
    background = tuple(float(x) for x in rng.uniform(0.15, 1.0, 3))
    base = tuple(float(x) for x in rng.uniform(0.3, 0.9, 3))
    opts = RenderOptions(
        views=1,
        frames=0,
        size=settings.size * settings.supersample,
        distance=float(rng.uniform(*settings.distance)),
        elevation_deg=float(rng.uniform(*settings.elevation_deg)),
        azimuth_deg=float(rng.uniform(0.0, 360.0)),
        focal_mm=float(rng.uniform(*settings.focal_mm)),
        background=background,
        base_color=base,
        seed=int(rng.integers(2**31)),
    )
    if settings.fill is not None:  # drawn last, so every other draw is the same with or without it
        fill = float(rng.uniform(*settings.fill))
        # a sphere of radius r at distance D spans r / (D tan(yfov / 2)) of the height, tan(yfov / 2) = sensor / 2f
        opts = opts.replace(distance=2.0 * opts.focal_mm / (opts.sensor_mm * fill))
    return opts


def camera_json(camera, options, supersample: int = 1) -> str:
    """The recorded camera: intrinsics (of the stored frames, ``supersample`` times smaller than the rendered
    ones) and the camera-to-world pose (OpenGL axes: the camera looks down -Z)."""
    return json.dumps(
        {
            "yfov": 2.0 * math.atan(camera.size / (2.0 * camera.focal_px)),
            "aspect": 1.0,
            "focal_px": float(camera.focal_px) / supersample,
            "size": int(camera.size) // supersample,
            "pose": np.asarray(camera.pose, float).round(6).tolist(),
            "znear": float(camera.znear),
            "zfar": float(camera.zfar),
            "azimuth_deg": options.azimuth_deg,
            "elevation_deg": options.elevation_deg,
            "distance": options.distance,
            "focal_mm": options.focal_mm,
        }
    )


def downsample(frames: np.ndarray, k: int) -> np.ndarray:
    """``(M, k*S, k*S, 3)`` uint8 frames to ``(M, S, S, 3)``, each output pixel the rounded mean of its k x k block."""
    if k == 1:
        return frames
    m, h, w, c = frames.shape
    if h % k or w % k:
        raise ValueError(f"frames of {h}x{w} do not divide by {k}")
    blocks = frames.reshape(m, h // k, k, w // k, k, c).astype(np.float32)
    return np.rint(blocks.mean((2, 4))).astype(np.uint8)


@dataclass
class VideoStage(TableStage):
    """``render-videos`` as a stage of the task framework: task ``k`` renders its clips into ``videos/task-k-*``."""

    out: Path
    data: Path
    settings: VideoSettings
    backend: str = "pyrender"
    asset_folders: tuple[Path, ...] = ()
    table = "videos"

    def __getstate__(self):  # the readers are opened again where the stage runs
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def execute(self, task: TableTask, sink: TaskSink, isolate: bool) -> dict:
        from mobjaverse.render import get_backend
        from mobjaverse.render.batch import AssetLookup
        from mobjaverse.shards import ShardReader
        from mobjaverse.tasks.worker import resource

        if "_clips" not in self.__dict__:
            self._clips = ShardReader(self.data, "clips")
            self._assets = AssetLookup(self.asset_folders)
        b = resource(("render-backend", self.backend), lambda: get_backend(self.backend))
        failed: dict[str, str] = {}
        written = 0
        for pos in task.rows:
            written += self._render_clip(pos, b, sink, failed)
            self.progress(1)
        return {"written": written, "failed": failed}

    def progress(self, clips: int) -> None:
        """Called after each clip (the driver's progress bar, when the stage runs in the driver)."""

    def _render_clip(self, pos: int, b, sink: TaskSink, failed: dict[str, str]) -> int:
        from mobjaverse.render import render_clip

        from .flow.data import encode_frame

        settings = self.settings
        clip = self._clips.clip(pos)
        if clip.motion.num_frames > settings.max_frames:
            m, n = clip.motion, settings.max_frames
            clip = clip.replace(motion=dataclasses.replace(m, rotations=m.rotations[:n], offsets=m.offsets[:n]))
        try:
            asset = self._assets.get(clip.asset_id)
        except Exception as e:  # noqa: BLE001 - a bad asset row costs its mesh, not the clip
            log.warning("%s: asset %s unreadable (%s); drawing bone capsules", clip.clip_id, clip.asset_id, e)
            asset = None
        radius = (settings.capsule_radius or 0.0) * clip.skeleton.extent()  # one per clip
        written = 0
        for v in range(settings.videos_per_clip):
            opts = random_view(settings, pos, v)
            if radius > 0:  # (a single joint has no extent: the renderer's radius then)
                opts = opts.replace(capsule_radius=radius)
            try:
                res = render_clip(clip, asset, opts, b)
            except Exception as e:  # noqa: BLE001 - one bad clip never stops a batch
                log.warning("render failed for %s: %s", clip.clip_id, e)
                failed[f"{clip.clip_id}/{v}"] = f"{type(e).__name__}: {e}"
                continue
            rgb = downsample(res.rgb[0], settings.supersample)  # (M, S, S, 3)
            frames = [encode_frame(f, settings.image_format) for f in rgb]
            draw = {
                "renderer": res.backend,
                "kind": res.kind,
                "textured": res.textured,
                "background": opts.background,
                "base_color": opts.base_color,
                "seed": opts.seed,
                "lighting": "renderer default",
                "capsule_radius": settings.capsule_radius,
                "supersample": settings.supersample,
            }
            sink.write(
                "videos",
                {
                    "clip_id": clip.clip_id,
                    "video_id": f"{clip.clip_id}/{v}",
                    "num_frames": len(frames),
                    "width": settings.size,
                    "height": settings.size,
                    "fps": float(clip.motion.fps),
                    "image_format": settings.image_format,
                    "frames": frames,
                    "camera": camera_json(res.cameras[0], opts, settings.supersample),
                    "render": json.dumps(draw),
                },
            )
            written += 1
        return written


def render_videos(
    data: str | os.PathLike,
    settings: VideoSettings | None = None,
    backend: str = "pyrender",
    assets_dir: str | os.PathLike | None = None,
    split: str | None = None,
    limit: int | None = None,
    clips_per_shard: int = 64,
    progress: bool = True,
    overwrite: bool = False,
) -> RenderSummary:
    """Render the clips of ``data`` into ``data/videos/``; see the module docstring.

    Raises:
        mobjaverse.tasks.PlanMismatch: ``data/videos`` was made otherwise and ``overwrite`` is off.
    """
    from tqdm import tqdm

    from mobjaverse.shards import ShardReader
    from mobjaverse.tasks.worker import drop_resource

    settings = settings or VideoSettings()
    data = Path(data)
    clips = ShardReader(data, "clips", columns=["clip_id", "split"])
    ids = clips.read_column("clip_id").to_pylist()
    positions = list(range(len(ids)))
    if split is not None:
        splits = clips.read_column("split").to_pylist()
        positions = [i for i in positions if splits[i] == split]
    if limit is not None:
        positions = positions[:limit]
    folders = tuple(Path(p) for p in (assets_dir, data) if p is not None)
    tasks = make_tasks(positions, [ids[i] for i in positions], clips_per_shard)
    plan = {
        "command": "topocap render-videos",
        "settings": dataclasses.asdict(settings),
        "backend": backend,
        "split": split,
        "limit": limit,
        "clips_per_shard": clips_per_shard,
        "input": {"clips": shard_identity(data, "clips"), "assets": [shard_identity(f, "assets") for f in folders]},
    }
    summary = RenderSummary()
    bar = tqdm(total=len(positions), desc="render-videos", unit="clip", disable=not progress)

    class Stage(VideoStage):
        def progress(self, clips: int) -> None:
            bar.update(clips)

    def done(task: TableTask, marker: dict) -> None:
        summary.written += marker["written"]
        summary.failed.update(marker["failed"])

    try:
        _, summary.skipped_tasks = build_table(
            data,
            "videos",
            plan,
            tasks,
            lambda out: Stage(out, data, settings, backend, folders),
            "topocap render-videos",
            overwrite,
            on_done=done,
        )
    finally:
        drop_resource(("render-backend", backend))
        bar.close()
    return summary

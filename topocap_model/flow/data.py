"""Video windows for the flow model: clip windows (the motion batch contract) joined with their rendered frames.

The ``videos`` table (``mobjaverse_schemas.VIDEO_SCHEMA``, written by ``topocap render-videos``) sits next to the clip
table. An item is a window of a clip plus the same frames of its video, decoded and resized to
``image_size``; when a ``features`` table (cached encoder tokens) is given, the window's tokens instead.
Clips without a video are skipped (counted in a warning). The collated batch adds

=================  =======================  ================================================
``frames``         uint8 (B, T, S, S, 3)    video frames (zero where missing or padded)
``features``       float32 (B, T, P, C)     cached tokens instead of ``frames``, when used
``video_mask``     bool (B, T)              True where the frame exists in the video
``camera_yaw``     float32 (B,)             the turn about +Y that takes the video's camera to the
                                            heading frame (:func:`.heading.camera_yaw`), at the window's
                                            first frame; present when the ``videos`` table is there
``joints_camera``  float32 (B, T, J, 3)     with ``joints=True``: the window's joints (elastic FK, metres)
                                            in its video camera's frame (OpenGL: in front is z < 0),
                                            zero where padded
``focal``          float32 (B,)             with ``joints=True``: that camera's focal length in half
                                            image widths (``2 * focal_px / size``)
=================  =======================  ================================================

Decoding the frames is most of what loading a window costs: a 64 px PNG frame takes about 0.15 ms, and a
batch of 4 x 16 frames about 5 % of a step of the smallest flow model (``flow_smoke``, one thread: 95 against
100 ms of CPU time per step over 200 steps). A dataset therefore keeps the frames it has decoded, resized, in a
cache bounded by ``frame_cache_mb``. The least recently used frame goes first, so a dataset larger than the
bound still works, only with fewer hits. A DataLoader worker holds a cache of its own.

``joints=True`` serves the true-joints diagnostic (:mod:`topocap_model.visual.joints`); it needs every video to
record its camera's pose and focal length, as ``topocap render-videos`` does.
"""

from __future__ import annotations

import io
import json
import logging
import os
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from mobjaverse import kinematics
from mobjaverse.shards import ShardReader, shard_files
from mobjaverse.torch_data import ClipWindowDataset, collate, make_sampler, training_draws
from mobjaverse_schemas import layout

from ..table_tasks import made_from_other, unfinished
from .heading import camera_yaw

log = logging.getLogger(__name__)


def decode_frame(data: bytes, size: int | None = None) -> np.ndarray:
    """One encoded frame -> ``(S, S, 3)`` uint8 (resized to ``size`` when given)."""
    from PIL import Image

    with Image.open(io.BytesIO(bytes(data))) as im:
        im = im.convert("RGB")
        if size is not None and im.size != (size, size):
            im = im.resize((size, size), Image.BILINEAR)
        return np.asarray(im, dtype=np.uint8)


def encode_frame(frame: np.ndarray, fmt: str = "png") -> bytes:
    """``(H, W, 3)`` uint8 -> PNG or JPEG bytes."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint8)).save(buf, format="JPEG" if fmt == "jpeg" else "PNG")
    return buf.getvalue()


class VideoWindowDataset(ClipWindowDataset):
    """:class:`ClipWindowDataset` restricted to clips with a video, each item carrying its frames.

    A clip with several videos (``render-videos --videos-per-clip``) gives, with ``random_crop`` (training),
    one of them per ``(seed, epoch, index)``, like the crop; without it (evaluation), its first.

    Args:
        root: dataset folder holding ``clips/`` and ``videos/`` (and ``features/`` when ``use_features``).
        image_size: frames are resized to this square size.
        use_features: read cached encoder tokens from ``features/`` instead of decoding frames.
        joints: also give each window's joints in its video camera's frame (``joints_camera``, ``focal``: the
            module docstring).
        frame_cache_mb: bound in MiB of the decoded-frame cache (the module docstring); 0 decodes every time.
        **kw: :class:`ClipWindowDataset` arguments (window, split, random_crop, seed, min_frames, ...).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        image_size: int = 64,
        use_features: bool = False,
        joints: bool = False,
        frame_cache_mb: float = 512.0,
        **kw,
    ):
        super().__init__(root, **kw)
        self.joints = joints
        if frame_cache_mb < 0:
            raise ValueError(f"frame_cache_mb must be >= 0, not {frame_cache_mb}")
        self.cache_frames = int(frame_cache_mb * 2**20) // (3 * image_size * image_size)  # capacity in frames
        self._cache: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()  # (video row, frame) -> frame
        if self.augment is not None:
            raise ValueError("VideoWindowDataset: motion augmentation would no longer match the video frames")
        self.image_size = image_size
        table = "features" if use_features else "videos"
        if not (Path(root) / table).is_dir() or not shard_files(root, table):
            hint = "topocap features" if use_features else "topocap render-videos"
            raise ValueError(f"{root}: no {table} table (run `{hint}` first)")
        why = unfinished(root, table) or (made_from_other(root, table, "videos") if use_features else None)
        if why is not None:  # an interrupted run's part of the table would train on some clips only
            raise ValueError(why)
        self.table = table
        cols = ["clip_id", "video_id", "features", "num_frames", "num_tokens", "dim"]
        cols = cols if use_features else ["clip_id", "video_id", "frames", "camera"]
        self.videos = ShardReader(root, table, columns=cols, cache_dir=None)
        by_clip: dict[str, list[int]] = {}
        for i, cid in enumerate(self.videos.read_column("clip_id").to_pylist()):
            by_clip.setdefault(cid, []).append(i)
        self.by_clip = by_clip  # clip id -> its video rows (render-videos --videos-per-clip)
        self.cameras = self._feature_cameras(root) if use_features else None
        ids = self.reader.read_column("clip_id").to_pylist()
        keep = np.array([ids[int(i)] in by_clip for i in self.indices], dtype=bool)
        if not keep.all():
            log.warning("%s: %d of %d clips have no %s row; skipped", root, int((~keep).sum()), len(keep), table)
        self.indices = self.indices[keep]
        self.topology_hashes = [h for h, k in zip(self.topology_hashes, keep, strict=True) if k]
        self.num_frames = self.num_frames[keep]

    def _feature_cameras(self, root) -> list[str | None] | None:
        """For a features table: the recorded camera of each row's video, from the videos table (None without
        one). A videos table's own rows carry their camera."""
        if not layout.table_dir(root, layout.VIDEOS).is_dir() or not shard_files(root, layout.VIDEOS):
            log.warning("%s: features without their videos table: no camera, taken as looking down -Z", root)
            return None
        videos = ShardReader(root, "videos", columns=["video_id", "camera"], cache_dir=None)
        by_video = dict(
            zip(videos.read_column("video_id").to_pylist(), videos.read_column("camera").to_pylist(), strict=True)
        )
        return [by_video.get(v) for v in self.videos.read_column("video_id").to_pylist()]

    def __getitem__(self, i: int) -> dict[str, Any]:
        item = super().__getitem__(i)
        rows = self.by_clip[item["clip_id"]]
        pos = rows[0]
        if len(rows) > 1 and self.random_crop:  # training: one of the clip's videos per (seed, epoch, item)
            pos = rows[int(np.random.default_rng([self.seed, self.epoch, int(i) % len(self), 1]).integers(len(rows)))]
        row = self.videos.raw_row(pos)
        start, t = int(item["start"]), len(item["rotations"])
        camera = row["camera"] if self.table == "videos" else (self.cameras[pos] if self.cameras else None)
        yaw = camera_yaw(camera, start) if camera is not None else None
        if yaw is not None:
            item["camera_yaw"] = yaw
        if self.joints:
            item["joints_camera"], item["focal"] = camera_joints(item, camera, start, row["video_id"])
        if self.table == "features":
            shape = (int(row["num_frames"]), int(row["num_tokens"]), int(row["dim"]))
            feats = np.frombuffer(row["features"], dtype="<f2").reshape(shape)
            item["features"] = np.asarray(feats[start : start + t], dtype=np.float32)
        else:
            item["frames"] = self._decoded(pos, row["frames"], start, t)
        return item

    def _decoded(self, pos: int, frames: Sequence[bytes], start: int, t: int) -> np.ndarray | None:
        """Frames ``start .. start + t`` of video row ``pos`` (its encoded ``frames``), decoded and resized, through
        the cache; None when the video has none of them."""
        out = []
        for k, data in enumerate(frames[start : start + t], start):
            frame = self._cache.get((pos, k))
            if frame is None:
                frame = decode_frame(data, self.image_size)
                if self.cache_frames > 0:
                    self._cache[pos, k] = frame
                    if len(self._cache) > self.cache_frames:
                        self._cache.popitem(last=False)
            else:
                self._cache.move_to_end((pos, k))
            out.append(frame)
        return np.stack(out) if out else None


def camera_joints(item: dict[str, Any], camera: str | dict | None, start: int, video: Any) -> tuple[np.ndarray, float]:
    """The window ``item``'s joints ``(T, J, 3)`` float32 in the frame of its video's ``camera`` (the ``videos``
    table's JSON; its ``pose`` is camera-to-world, one for the video or one per frame, of which frames ``start``
    onwards are used) and the focal length in half image widths. ValueError naming ``video`` when the camera
    records no pose or focal length."""
    cam = json.loads(camera) if isinstance(camera, str) else camera
    if not isinstance(cam, dict) or cam.get("pose") is None or not cam.get("focal_px") or not cam.get("size"):
        raise ValueError(
            f"video {video}: its camera records no pose, focal_px and size, so its clip's "
            "joints cannot be seen through it (joints=True needs `topocap render-videos`)"
        )
    fk = kinematics.forward(
        item["parents"], item["rest_rotations"], item["rest_positions"], item["rotations"], item["offsets"]
    )
    world = fk[1]  # (T, J, 3) metres
    pose = np.asarray(cam["pose"], dtype=np.float64)
    t = len(world)
    if pose.ndim == 3:
        pose = pose[np.clip(np.arange(start, start + t), 0, len(pose) - 1)]  # (T, 4, 4)
    if pose.shape[-2:] != (4, 4) or not np.isfinite(pose).all():
        raise ValueError(f"video {video}: camera pose must be a finite 4x4 matrix (or one per frame)")
    to_camera = np.linalg.inv(pose)  # (4, 4) or (T, 4, 4)
    rot, shift = to_camera[..., :3, :3], to_camera[..., :3, 3]
    if rot.ndim == 2:
        rot, shift = rot[None], shift[None]
    points = np.einsum("tij,tkj->tki", rot, world) + shift[:, None]  # (T, J, 3)
    return points.astype(np.float32), 2.0 * float(cam["focal_px"]) / float(cam["size"])


def collate_video(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """:func:`mobjaverse.torch_data.collate` plus ``frames`` (or ``features``), ``video_mask``, and the optional
    keys of the module docstring."""
    out = collate(items)
    b, t = out["frame_mask"].shape
    mask = torch.zeros(b, t, dtype=torch.bool)
    key = "features" if "features" in items[0] else "frames"
    ref = next((it[key] for it in items if it.get(key) is not None), None)
    if ref is None:
        raise ValueError(f"no item of the batch has {key}")
    arr = np.zeros((b, t, *ref.shape[1:]), dtype=ref.dtype)
    for k, it in enumerate(items):
        v = it.get(key)
        if v is not None:
            n = min(len(v), t)
            arr[k, :n] = v[:n]
            mask[k, :n] = True
    out[key] = torch.from_numpy(arr)
    out["video_mask"] = mask & out["frame_mask"]
    if any("camera_yaw" in it for it in items):  # a clip without a recorded camera: seen looking down -Z
        out["camera_yaw"] = torch.tensor([float(it.get("camera_yaw", 0.0)) for it in items], dtype=torch.float32)
    if "joints_camera" in items[0]:
        points = np.zeros((b, t, out["joint_mask"].shape[1], 3), dtype=np.float32)
        for k, it in enumerate(items):
            n, j = min(len(it["joints_camera"]), t), it["joints_camera"].shape[1]
            points[k, :n, :j] = it["joints_camera"][:n]
        out["joints_camera"] = torch.from_numpy(points)
        out["focal"] = torch.tensor([float(it["focal"]) for it in items], dtype=torch.float32)
    return out


def make_video_loader(
    root,
    batch_size: int,
    window: int | None,
    image_size: int,
    split=None,
    seed: int = 0,
    balanced: bool = True,
    num_workers: int = 0,
    num_samples: int | None = None,
    use_features: bool = False,
    whole_batches: bool = False,
    joints: bool = False,
    frame_cache_mb: float = 512.0,
) -> DataLoader:
    """A DataLoader of collated video windows (see :class:`VideoWindowDataset`; ``num_samples`` and
    ``whole_batches`` as in :func:`mobjaverse.torch_data.make_loader`)."""
    ds = VideoWindowDataset(
        root,
        image_size=image_size,
        use_features=use_features,
        joints=joints,
        window=window,
        split=split,
        seed=seed,
        min_frames=2,
        frame_cache_mb=frame_cache_mb,
    )
    if len(ds) == 0:
        raise ValueError(f"{root}: no clips with a video (split={split!r})")
    sampler = make_sampler(ds, balanced, seed, training_draws(len(ds), batch_size, num_samples, whole_batches))
    return DataLoader(
        ds,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate_video,
        persistent_workers=num_workers > 0,
    )

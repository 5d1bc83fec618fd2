"""Video to animation for any rig, in one forward pass (the paper's headline use, Sec. 4.4 and 6).

1. Frames: a video file (decoded by imageio through PyAV or ffmpeg) or a folder of images (sorted by name).
2. The rig: any file ``mobjaverse ingest`` reads; its first asset (skeleton, mesh, skin) is the target.
   A rig outside the range the model was built for (joint count, depth, children per joint) is refused.
3. The flow model samples z for consecutive windows of the training window's length (the root of each
   window starts where the previous one ended); the frozen CVAE decodes z on the rig.
4. Output: the motion written into a copy of the rig's glTF as a new animation (glTF/GLB rigs, with
   mesh, skin, materials and the existing animations kept), or for other formats a glTF of the rig's
   skeleton, mesh and skin with the animation (``mobjaverse.writers.gltf``); a BVH on request; and with
   ``compare`` an MP4 of the input frames beside the rig rendered with the predicted motion.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mobjaverse.data import Asset, Clip, Motion, Provenance

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
MAX_JOINTS = 512  # the model's attention is quadratic in joints; larger rigs are outside what it was built for


def read_frames(
    path: str | os.PathLike, max_frames: int = 2000, fps: float | None = None, size: int | None = None
) -> tuple[np.ndarray, float]:
    """``(T, H, W, 3)`` uint8 frames and the frame rate of a video file or a folder of images.

    ``size`` resizes every frame to a square of that side. A folder's frame rate is ``fps`` (default 30); a
    video's is read from the file unless ``fps`` is given. ValueError naming the file when it cannot be decoded.
    """
    from ..flow.data import decode_frame

    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"{path}: no image files ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        frames = []
        for f in files[:max_frames]:
            try:
                frames.append(decode_frame(f.read_bytes(), size))
            except Exception as e:  # noqa: BLE001 - PIL raises several types
                raise ValueError(f"{f}: cannot decode this image ({e})") from e
        return _same_size(frames, path), float(fps or 30.0)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such video or folder")
    try:
        import imageio.v3 as iio
    except ImportError as e:
        raise ImportError("reading videos needs imageio with PyAV: pip install 'mobjaverse[video]'") from e
    try:
        meta = iio.immeta(path)
        frames = []
        for k, f in enumerate(iio.imiter(path)):
            if k >= max_frames:
                break
            frames.append(_rgb(f, size))
    except Exception as e:  # noqa: BLE001 - the plugins raise many types for a bad file
        raise ValueError(f"{path}: cannot decode this video ({type(e).__name__}: {e})") from e
    if len(frames) < 2:
        raise ValueError(f"{path}: {len(frames)} decodable frame(s); a video needs at least 2")
    return _same_size(frames, path), float(fps or meta.get("fps") or 30.0)


def _rgb(frame: np.ndarray, size: int | None) -> np.ndarray:
    from PIL import Image

    f = np.asarray(frame)
    if f.ndim == 2:
        f = np.repeat(f[..., None], 3, -1)
    f = f[..., :3].astype(np.uint8)
    if size is not None and f.shape[:2] != (size, size):
        f = np.asarray(Image.fromarray(f).resize((size, size), Image.BILINEAR))
    return f


def _same_size(frames: list[np.ndarray], path: Path) -> np.ndarray:
    shapes = {f.shape for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"{path}: frames of different sizes {sorted(shapes)}")
    return np.stack(frames)


def load_rig(path: str | os.PathLike) -> tuple[Asset, Clip]:
    """The first asset of a rig file and a clip on its skeleton (any format ``mobjaverse ingest`` reads)."""
    from mobjaverse.readers import IngestError, read_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such rig file")
    try:
        result = read_file(path)
    except IngestError as e:
        raise ValueError(f"{path}: cannot read this rig ({e})") from e
    if not result.assets:
        raise ValueError(f"{path}: no rig (skeleton) in this file")
    asset = result.assets[0]
    clip = next((c for c in result.clips if c.asset_id == asset.asset_id), None)
    if clip is None:
        clip = Clip(
            f"{asset.asset_id}/rest",
            asset.asset_id,
            "rest",
            asset.skeleton,
            _rest_motion(asset.skeleton.num_joints, 1, 30.0),
            asset.provenance,
        )
    return asset, clip


def _bvh_scale(units: str, meta: dict) -> float:
    """File units per metre of the BVH that ``animate --units`` asks for."""
    if units in ("metres", "m"):
        return 1.0
    if units == "cm":
        return 100.0
    if units != "source":
        raise ValueError(f"unknown units {units!r}: choose one of source, metres, cm")
    scale = meta.get("unit_scale")  # metres per unit of the rig file
    return 1.0 / float(scale) if isinstance(scale, int | float) and 0 < scale < float("inf") else 1.0


def _rest_motion(joints: int, frames: int, fps: float) -> Motion:
    rot = np.tile(np.array([1, 0, 0, 0], np.float32), (frames, joints, 1))
    return Motion(fps, rot, np.zeros((frames, joints, 3), np.float32))


def check_rig(skeleton, cvae_cfg, path) -> None:
    """ValueError when the rig is outside the validated range of the model."""
    from mobjaverse.topology import children_lists, joint_depths

    j = skeleton.num_joints
    if j < 2:
        raise ValueError(f"{path}: the rig has {j} joint; the model animates skeletons of 2 to {MAX_JOINTS} joints")
    if j > MAX_JOINTS:
        raise ValueError(f"{path}: the rig has {j} joints, more than the {MAX_JOINTS} the model was built for")
    depth = int(joint_depths(skeleton.parents).max())
    kids = max(len(c) for c in children_lists(skeleton.parents))
    if depth >= cvae_cfg.role_buckets or kids >= cvae_cfg.role_buckets:
        raise ValueError(
            f"{path}: the rig's depth {depth} or branching {kids} is outside the model's structural "
            f"range (< {cvae_cfg.role_buckets})"
        )
    ext = float(np.ptp(skeleton.rest_positions, axis=0).max())
    if not np.isfinite(ext) or ext <= 1e-6:
        raise ValueError(f"{path}: the rig's rest joints all lie at one point; it has no extent to normalise")


@torch.no_grad()
def predict_motion(
    model,
    frames: np.ndarray,
    clip: Clip,
    fps: float,
    stride: int = 1,
    steps: int | None = None,
    method: str | None = None,
    seed: int = 0,
    window: int = 32,
    progress: bool = True,
    camera_azimuth_deg: float = 0.0,
    temperature: float | None = None,
) -> Clip:
    """The motion of ``frames (T, H, W, 3)`` on ``clip``'s skeleton, window by window, as a new clip.

    ``camera_azimuth_deg``: where the camera stood around the character, from +Z towards +X (the renderer's
    azimuth; 0: in front of a character facing +Z). The flow model reads the motion in the camera's heading
    frame (:mod:`topocap_model.flow.heading`), so this sets the direction in which the output travels.
    """
    from mobjaverse.torch_data import collate

    from .. import rotations as R
    from ..retarget import clip_item

    t_all = len(frames)
    rots, offs = [], []
    shift = None  # (1, 3) normalised root offset where the next window starts
    starts = list(range(0, t_all, window))
    for k, s0 in enumerate(tqdm(starts, desc="animate", unit="window", disable=not progress)):
        chunk = frames[s0 : s0 + window]
        t = len(chunk)
        item = clip_item(dataclasses.replace(clip, motion=_rest_motion(clip.skeleton.num_joints, t, fps)))
        batch = collate([item])
        batch["frames"] = torch.from_numpy(np.ascontiguousarray(chunk))[None]  # (1, T, H, W, 3)
        batch["video_mask"] = torch.ones(1, t, dtype=torch.bool)
        batch["camera_yaw"] = torch.tensor([-np.radians(camera_azimuth_deg)], dtype=torch.float32)
        z = model.sample(
            batch, stride=stride, steps=steps, method=method, seed=seed + k, temperature=temperature
        )  # (1, T, L, d)
        out = model.decode(z, batch, shift)
        rot = R.normalize(out["local_rot"].float())[0].numpy()  # (T, J, 4)
        off = out["offsets_m"][0].numpy()  # (T, J, 3) metres
        shift = out["local_off"][:, -1, 0].float()  # where this window's root ended (normalised)
        rots.append(rot)
        offs.append(off)
    digest = hashlib.sha256(f"animate:{clip.clip_id}:{t_all}:{seed}".encode()).hexdigest()
    prov = Provenance(
        f"animate://{clip.provenance.source_path}", digest, "topocap_animate", clip.provenance.licence, fps
    )
    return Clip(
        f"{clip.asset_id}/anim{digest[:8]}",
        clip.asset_id,
        "topocap_animate",
        clip.skeleton,
        Motion(fps, np.concatenate(rots), np.concatenate(offs)),
        prov,
        clip.joint_skin_weight,
        {"animate_frames": t_all, "animate_stride": stride},
    )


def animate(
    video: str | os.PathLike,
    rig: str | os.PathLike,
    out: str | os.PathLike,
    checkpoint: str | os.PathLike,
    bvh: str | os.PathLike | None = None,
    compare: str | os.PathLike | None = None,
    stride: int = 1,
    steps: int | None = None,
    method: str | None = None,
    seed: int = 0,
    fps: float | None = None,
    max_frames: int = 2000,
    progress: bool = True,
    camera_azimuth_deg: float = 0.0,
    temperature: float | None = None,
    units: str = "source",
) -> tuple[dict[str, Path], Clip]:
    """Run the whole pipeline (module docstring); returns the written paths by kind and the predicted clip.

    ``units``: the BVH's lengths: ``source`` (the rig file's own unit, as its reader recorded it), ``metres``
    or ``cm``; the motion is in the rig file's placement, and the glTF in metres.

    ``camera_azimuth_deg``: see :func:`predict_motion`; the comparison video is rendered from there too.
    ``temperature``: the sampling temperature (default: the model config's; 0: deterministic)."""
    from ..checkpoint import load_model

    model, meta = load_model(checkpoint, map_location="cpu")
    if meta["model_name"] != "flow":
        raise ValueError(f"{checkpoint}: holds a {meta['model_name']} model; animate needs a flow model")
    out = Path(out)
    if out.suffix.lower() != ".glb":
        raise ValueError(f"{out}: the output is a .glb file")
    asset, rest_clip = load_rig(rig)
    check_rig(asset.skeleton, model.cvae.cfg, rig)
    frames, fps = read_frames(video, max_frames=max_frames, fps=fps)
    window = int(meta.get("train_config", {}).get("window", 32))
    log.info(
        "animating %d frames at %.1f fps onto %s (%d joints), windows of %d",
        len(frames),
        fps,
        rig,
        asset.skeleton.num_joints,
        window,
    )
    clip = predict_motion(
        model, frames, rest_clip, fps, stride, steps, method, seed, window, progress, camera_azimuth_deg, temperature
    )
    paths: dict[str, Path] = {}
    if Path(rig).suffix.lower() in (".glb", ".gltf") and asset.meta.get("joint_nodes"):
        from .gltf_animation import write_animation

        paths["glb"] = write_animation(rig, clip, asset, out)
    else:
        from mobjaverse.writers.gltf import write_gltf

        out.parent.mkdir(parents=True, exist_ok=True)
        paths["glb"] = write_gltf(
            clip, out, asset=asset if asset.mesh is not None and asset.skin is not None else None
        )
    if bvh:
        from mobjaverse.writers.bvh import write_bvh

        write_bvh(clip, bvh, length_scale=_bvh_scale(units, {**asset.meta, **rest_clip.meta}))
        paths["bvh"] = Path(bvh)
    if compare:
        from .compare import write_comparison

        paths["compare"] = write_comparison(frames, clip, asset, compare, fps, azimuth_deg=camera_azimuth_deg)
    return paths, clip

"""Where a flow model's position error is: pose, and travel along each axis of the video camera's heading frame.

    python -m experiments.flow_diagnostics --data VIDEO_DATA RUN [RUN ...] [--splits val_seen val_unseen]
                                                        [--max-clips N] [--window 16] [--out TABLE.md]
                                                        [--z-noise 0.1 0.3 0.6] [--latent-parts] [--keypoints]

For every run folder (the output of :mod:`.flow_results`, or any folder with a trained flow model under
``RUN/flow``) and split, one row per reading of the videos: the flow model's deterministic sample
(``flow T=0``), its regression head (``regress``, when it has one), the frozen CVAE reconstructing the clip
itself (``cvae``: the floor any reading of z has) and the two trivial baselines. Columns: MPJPE, pose MPJPE
and travel as in the evaluation tables, then the travel error along the camera heading frame's axes
(:func:`topocap_model.metrics.travel_along_view`): lateral and vertical, which a video shows as a shift in
the image, and depth, along the view, which it shows only as a change of size. The ``train`` split (with
``--max-clips``) says whether a shortfall is fitting or generalising. Tables go to stdout and, with ``--out``,
to a Markdown file.

``--z-noise S ...`` adds rows that say how precisely a reading must know z (:func:`latent_readings`): the
CVAE's own z with Gaussian noise of ``S`` standard deviations of each latent channel added (``cvae + noise
S``; the regression head's ``aux_mse`` of about ``S**2`` is that far off), each clip's z averaged over its
frames (``cvae time-mean``: the right motion on average, no change within the window) and the flow model's
mean z in every frame (``mean z``: knowing nothing of the video).

``--latent-parts`` adds a second table (:func:`diagnose_latents`) of how much of z itself a reading gets, in
the flow model's standardised units (mean squares per channel): z's variance split into the part between
windows (each window's mean over its frames, about the data's mean) and the part within them (each frame
about its window's mean: what changes from frame to frame, where a limb's swing is), and the reading's
squared error split the same way. An error within as large as the variance within means the frame-to-frame
changes are not read at all.

``--keypoints`` adds a table (:func:`diagnose_keypoints`) of how well a flow model with the keypoint encoder
(``model.encoder=keypoints``) finds the rig's joints in the frames: the mean distance of its detections from the
joints' true image positions, in pixels of the frames it reads, and the share within 2 and 4 pixels, over every
frame and every joint inside the frame, against a reference that knows where the character is but nothing of its
pose: every joint put at the frame's true joint centroid. A detector no better than the reference has found the
character, not its limbs. It needs videos with a recorded camera.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import torch

from . import diagnostics  # noqa: F401 (registers model.encoder=joints)

log = logging.getLogger(__name__)
COLUMNS = ("MPJPE", "pose MPJPE", "travel", "lateral", "vertical", "depth")


def error_parts(batch: dict, local_rot: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """``(B, 6)`` per sample, mm: MPJPE, pose MPJPE, travel and its lateral, vertical and depth parts."""
    from topocap_model import metrics as M

    pred, true = M.posed_positions(batch, local_rot, offsets)
    jm, fm = batch["joint_mask"], batch["frame_mask"]
    mm = M.mm_scale(batch["rest_positions"], jm)
    yaw = batch.get("camera_yaw", torch.zeros(len(jm)))
    pose, travel = M.pose_and_travel(pred, true, jm, fm, mm)
    along = M.travel_along_view(pred, true, jm, fm, mm, yaw)
    return torch.cat([M.mpjpe(pred, true, jm, fm, mm)[:, None], pose[:, None], travel[:, None], along], 1)


def window_mean(x: torch.Tensor, frame_mask: torch.Tensor) -> torch.Tensor:
    """``(B, 1, ...)``: the mean of ``x (B, T, ...)`` over each window's real frames (``frame_mask (B, T)``)."""
    w = frame_mask.to(x.dtype).view(*frame_mask.shape, *(1,) * (x.dim() - 2))
    return (x * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)


def flow_readings(flow, data: str | Path, split: str | None, window: int, max_clips: int | None, seed: int):
    """Per batch of the clips of ``split`` that have a video: ``(batch, {reading: z (B, T, L, d)})`` (CVAE scale)
    of the flow model's deterministic sample (``flow T=0``) and, when it has one, its regression head
    (``regress``), with every frame as evidence. The caller sets the grad mode."""
    from topocap_model.evaluate import _loader

    flow.eval()
    loader = _loader(
        data,
        split,
        window,
        8,
        max_clips,
        video=True,
        image_size=flow.cfg.image_size,
        joints=flow.encoder.reads == "joints",
    )
    for k, batch in enumerate(loader):
        cond = flow.conditioning(batch, 1)
        z = {"flow T=0": flow.sample(batch, seed=seed + 1000 * k, temperature=0.0, cond=cond)}
        if getattr(flow, "aux_head", None) is not None:
            z["regress"] = flow.regress(batch, cond=cond)
        yield batch, z


def latent_readings(
    flow, mu: torch.Tensor, frame_mask: torch.Tensor, z_noise=(), generator: torch.Generator | None = None
) -> dict[str, torch.Tensor]:
    """The sensitivity readings of the module docstring: name -> z ``(B, T, L, d)`` (CVAE scale) from the CVAE's
    mean ``mu`` of the clips, for each noise scale of ``z_noise`` (in the flow model's per-channel ``z_std``)
    and the two references."""
    out = {}
    for s in z_noise:
        noise = torch.randn(mu.shape, generator=generator, dtype=mu.dtype).to(mu.device)
        out[f"cvae + noise {s:g}"] = mu + float(s) * flow.z_std * noise
    out["cvae time-mean"] = window_mean(mu, frame_mask).expand_as(mu)
    out["mean z"] = flow.z_mean.expand_as(mu)
    return out


@torch.no_grad()
def diagnose(
    flow,
    data: str | Path,
    split: str | None,
    window: int = 16,
    max_clips: int | None = None,
    seed: int = 0,
    z_noise=(),
) -> tuple[dict[str, list[float]], int]:
    """Mean :func:`error_parts` per reading (module docstring) over the clips of ``split`` that have a video,
    and the number of clips; ``z_noise``: also :func:`latent_readings` (empty: none)."""
    from topocap_model import baselines
    from topocap_model.cvae import root_shift

    acc: dict[str, list[torch.Tensor]] = {}
    for k, (batch, readings) in enumerate(flow_readings(flow, data, split, window, max_clips, seed)):
        shift = root_shift(batch, flow.cvae.skeleton_tokens(batch))
        mu = flow.cvae(flow.in_heading_frame(batch), sample=False)["mu"]
        readings["cvae"] = mu
        if z_noise:
            gen = torch.Generator().manual_seed(seed + 1000 * k)
            readings.update(latent_readings(flow, mu, batch["frame_mask"], z_noise, gen))
        for name, z in readings.items():
            out = flow.decode(z, batch, shift)
            acc.setdefault(name, []).append(error_parts(batch, out["local_rot"], out["offsets_m"]))
        for name in baselines.BASELINES:
            acc.setdefault(name, []).append(error_parts(batch, *baselines.predict(name, batch)))
    clips = sum(len(x) for x in acc["cvae"]) if acc else 0
    return {name: torch.cat(v).mean(0).tolist() for name, v in acc.items()}, clips


def latent_parts(pred: torch.Tensor, target: torch.Tensor, frame_mask: torch.Tensor) -> torch.Tensor:
    """``(5,)`` sums over the real frames and channels of z ``(B, T, L, d)``: the target's squared deviation
    between windows and within them, the reading's squared error between and within, and the count (see the
    module docstring; divide the first four by the last for means)."""
    w = frame_mask.to(target.dtype)[:, :, None, None]  # (B, T, 1, 1)
    n = w.sum() * target.shape[2] * target.shape[3]

    def split(x):  # (per-window mean (B, 1, L, d), deviation from it (B, T, L, d))
        m = window_mean(x, frame_mask)
        return m, x - m

    grand = (target * w).sum() / n.clamp_min(1.0)
    tb, tw = split(target)
    eb, ew = split(pred - target)
    sums = [((tb - grand) ** 2 * w).sum(), (tw**2 * w).sum(), (eb**2 * w).sum(), (ew**2 * w).sum(), n]
    return torch.stack(sums)


@torch.no_grad()
def diagnose_latents(
    flow, data: str | Path, split: str | None, window: int = 16, max_clips: int | None = None, seed: int = 0
) -> dict[str, list[float]]:
    """``reading -> [variance between, variance within, error between, error within]`` (standardised z, means
    per frame and channel; module docstring) of the flow model's deterministic sample and, when it has one,
    its regression head, over the clips of ``split`` that have a video."""
    acc: dict[str, torch.Tensor] = {}
    for batch, readings in flow_readings(flow, data, split, window, max_clips, seed):
        target = flow.target_latent(batch)  # standardised
        for name, z in readings.items():
            parts = latent_parts((z - flow.z_mean) / flow.z_std, target, batch["frame_mask"])
            acc[name] = acc.get(name, 0) + parts
    return {name: (v[:4] / v[4].clamp_min(1.0)).tolist() for name, v in acc.items()}


@torch.no_grad()
def diagnose_keypoints(
    flow, data: str | Path, split: str | None, window: int = 16, max_clips: int | None = None
) -> dict[str, float]:
    """The keypoint encoder's detection error over the clips of ``split`` that have a video (module docstring):
    ``clips``, ``joints`` (joint-frames counted), ``mean_px``, ``within_2px``, ``within_4px`` and the centroid
    reference's ``centroid_px``, in pixels of the ``image_size`` frames the model reads."""
    from topocap_model.evaluate import _loader
    from topocap_model.flow.locate import joint_labels

    if flow.encoder.reads != "frames_and_rig":
        raise ValueError(
            f"--keypoints: this flow model's encoder ({flow.cfg.encoder!r}) finds no joints; train it "
            "with model.encoder=keypoints"
        )
    flow.eval()
    loader = _loader(data, split, window, 8, max_clips, video=True, image_size=flow.cfg.image_size, joints=True)
    half = flow.cfg.image_size / 2.0  # pixels per normalised image unit
    dist, ref, clips = [], [], 0
    for batch in loader:
        extras: dict = {}
        flow.visual_tokens(batch, extras)
        uv, valid = joint_labels(batch, flow.visible_frames(batch), in_frame=True)  # (B, T, J, 2), (B, T, J)
        w = valid[..., None].float()
        centroid = (uv * w).sum(2, keepdim=True) / w.sum(2, keepdim=True).clamp_min(1.0)  # (B, T, 1, 2)
        dist.append(((extras["keypoints"][..., :2] - uv).norm(dim=-1) * half)[valid])
        ref.append(((centroid - uv).norm(dim=-1) * half)[valid])
        clips += len(uv)
    d, r = torch.cat(dist), torch.cat(ref)
    return {
        "clips": clips,
        "joints": len(d),
        "mean_px": float(d.mean()),
        "within_2px": float((d <= 2).float().mean()),
        "within_4px": float((d <= 4).float().mean()),
        "centroid_px": float(r.mean()),
    }


def format_rows(run: str, split: str, rows: dict[str, list[float]], clips: int) -> str:
    """Markdown table rows of :func:`diagnose`'s result (the header is :func:`main`'s)."""
    return "\n".join(
        f"| {run} | {split} | {name} | {clips} | " + " | ".join(f"{x:.1f}" for x in vals) + " |"
        for name, vals in rows.items()
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m experiments.flow_diagnostics",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--data", type=Path, required=True, help="the videos' dataset folder (clips/ and videos/)")
    p.add_argument("runs", nargs="+", type=Path, help="run folders with a trained flow model under RUN/flow")
    p.add_argument(
        "--splits", nargs="+", default=["val_seen", "val_unseen"], help="splits to read ('all': every clip)"
    )
    p.add_argument("--max-clips", type=int, default=None, help="at most this many clips per split")
    p.add_argument("--window", type=int, default=16)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    p.add_argument(
        "--z-noise",
        type=float,
        nargs="*",
        default=[],
        metavar="S",
        help="also the sensitivity rows: the CVAE's z with noise of S latent standard deviations, its "
        "time-mean and the mean z (module docstring)",
    )
    p.add_argument(
        "--latent-parts",
        action="store_true",
        help="also the table of z's variance and each reading's error, between and within windows",
    )
    p.add_argument(
        "--keypoints",
        action="store_true",
        help="also the keypoint encoder's detection error in pixels (model.encoder=keypoints)",
    )
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(a.threads)
    from topocap_model.checkpoint import load_model

    head = "| run | split | reading | clips | " + " | ".join(f"{c} (mm)" for c in COLUMNS) + " |"
    body = [head, "|" + "---|" * (4 + len(COLUMNS))]
    latent_body = []  # the --latent-parts table's rows
    keypoint_body = []  # the --keypoints table's rows
    for run in a.runs:
        flow, _ = load_model(run / "flow" if (run / "flow").is_dir() else run)
        for split in a.splits:
            which = None if split == "all" else split
            rows, clips = diagnose(flow, a.data, which, a.window, a.max_clips, z_noise=a.z_noise)
            body.append(format_rows(run.name, split, rows, clips))
            if a.latent_parts:
                for name, v in diagnose_latents(flow, a.data, which, a.window, a.max_clips).items():
                    cells = " | ".join(f"{x:.3f}" for x in v)
                    latent_body.append(f"| {run.name} | {split} | {name} | {cells} |")
            if a.keypoints:
                k = diagnose_keypoints(flow, a.data, which, a.window, a.max_clips)
                keypoint_body.append(
                    f"| {run.name} | {split} | {k['clips']} | {k['joints']} | {k['mean_px']:.2f} | "
                    f"{100 * k['within_2px']:.1f} | {100 * k['within_4px']:.1f} | "
                    f"{k['centroid_px']:.2f} |"
                )
    if a.latent_parts:
        body += [
            "",
            "| run | split | reading | var. between | var. within | error between | error within |",
            "|---|---|---|---|---|---|---|",
            *latent_body,
        ]
    if a.keypoints:
        body += [
            "",
            f"| run | split | clips | joint-frames | detection error (px of {flow.cfg.image_size}) | "
            "within 2 px (%) | within 4 px (%) | centroid reference (px) |",
            "|---|---|---|---|---|---|---|---|",
            *keypoint_body,
        ]
    text = "\n".join(body)
    print(text)  # the table is the command's output
    if a.out is not None:
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

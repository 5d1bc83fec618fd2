"""TopoCap stage II (the paper's Sec. 4.4): video + target rig -> z (B, T, L, d) by latent flow matching.

Parts, one module each: the visual encoder (:mod:`topocap_model.visual`), the context refinement transformer
(:mod:`.context`), canonical structural injection (here: the frozen CVAE's encoder applied to a zero-motion
sequence of the target rig gives ``C_skel``), the latent DiT (:mod:`.dit`), the rectified-flow path
(:mod:`.path`) and the Euler/Heun samplers (:mod:`.sampler`). The frozen CVAE's decoder turns a sampled z
into motion on the target rig.

z is standardised per channel (``z_mean``, ``z_std`` buffers measured on training data before the first
step) so the flow works at unit scale whatever the CVAE's latent scale. z describes the motion in the video's
camera heading frame (:mod:`.heading`), where the video can tell where the character travels.

Sparse keyframe conditioning: only every ``stride``-th frame carries visual evidence; the others get the
refiner's learnable missing-frame tokens. Training draws a stride per clip from ``keyframe_strides`` and
also hides each frame with probability ``frame_dropout``, after a warm-up (``keyframe_warmup``, a fraction of
the training budget) that shows every frame and, with ``keyframe_ramp``, a further fraction over which the share of
clips that see every frame (``keyframe_dense``) falls from 1 to the value set.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from ..cvae import GraphCVAE
from ..visual import build_encoder, frames_to_tensor
from .context import ContextRefiner
from .dit import LatentDiT
from .sampler import initial_noise, solve


@dataclass
class FlowConfig:
    dim: int = 128  # width of the refiner and the DiT
    heads: int = 4
    depth: int = 4  # DiT blocks
    context_layers: int = 2  # (temporal, global) attention pairs of the context refiner
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    # visual encoder
    # builtin (trained from scratch), dinov2 (frozen, local checkpoint folder) or joints: a diagnostic that reads
    # the clip's true joints through the video's camera instead of its pixels (visual/joints.py), to tell whether a
    # shortfall is the pixels' or the rest of the model's; it cannot read a user's video
    # keypoints: the built-in backbone with a heat map per joint of the target rig (visual/keypoints.py): a 2D keypoint
    # detector whose detections are read as the joints diagnostic reads true 2D joints; trained with w_keypoints
    encoder: str = "builtin"
    encoder_path: str | None = None  # the dinov2 checkpoint folder (config.json + weights)
    encoder_width: int = 64  # builtin encoder's token width
    grid: int = 4  # patch tokens per side per frame after pooling (grid**2 patch tokens)
    # builtin encoder: K soft keypoints (a spatial softmax of K heat maps) read into one more token per frame,
    # where the character is and how far it spreads (visual/builtin.py); 0: the patch tokens only
    encoder_keypoints: int = 0
    encoder_depth: int = 1  # builtin encoder: convolutions per stage (extra ones are residual, at the same resolution)
    joint_depth: bool = False  # encoder=joints: also each joint's 3D position in the camera's frame, not (u, v) alone
    joint_relations: bool = True  # encoder=joints: each point's difference from its parent's, and joint self-attention
    # encoder=joints: Gaussian noise of this many pixels (of image_size frames) added to every joint's image position,
    # in training and evaluation: a detector's error, to ask how precisely the joints must be found (0: exact)
    joint_noise_px: float = 0.0
    image_size: int = 64  # frames are resized to image_size x image_size
    cached_features: bool = False  # train on the features table (topocap features) instead of decoding frames
    frame_cache_mb: float = 512.0  # training: decoded video frames kept per dataset (topocap_model.flow.data)
    # the frozen stage-I model
    cvae_checkpoint: str | None = None  # run folder / weights of a trained CVAE (read before training)
    cvae_config: dict = field(default_factory=dict)  # that CVAE's config, stored so a checkpoint is self-contained
    # training
    keyframe_strides: list = field(default_factory=lambda: [1, 4, 8])  # evidence every X frames, X drawn per clip
    frame_dropout: float = 0.1  # further probability of hiding a frame's evidence
    # the first keyframe_warmup of the training budget (a fraction of the steps or of the time budget, whichever
    # runs out first) shows every frame: stride 1 and no dropout; keyframe_strides and frame_dropout apply after it.
    # Trained on sparse keyframes from the start, the heads learn to guess no change between frames
    # (benchmarks/results/topocap-log.md); this lets them learn to read each frame first
    keyframe_warmup: float = 0.0
    # after the warm-up, over the next keyframe_ramp of the budget, the share of windows that see every frame falls
    # linearly from 1 to keyframe_dense, so the strides come in gradually rather than at once (0: at once)
    keyframe_ramp: float = 0.0
    # the share of training windows that see every frame (stride 1, no dropout) whatever their drawn stride:
    # a mix of dense and sparse windows (0: every window draws its stride)
    keyframe_dense: float = 0.0
    logit_mean: float = 0.0  # logit-normal flow-time distribution
    logit_std: float = 1.0
    # auxiliary latent regression: a linear head reads each frame's z from the refined visual context, trained by
    # MSE with weight w_aux (0: no head). It gives the visual encoder a direct, low-noise signal to read the motion
    # (the velocity loss alone reaches it through the DiT, mixed with noise), and TopoCapFlow.regress is a
    # deterministic reading of the video to compare the flow samples with (topocap eval flow's "regress" rows)
    w_aux: float = 0.0
    # the head's reading also decoded by the frozen CVAE and compared with the clip's motion: MSE of the global joint
    # positions (normalised, rest extent 1), weight w_aux_pos (0: off; needs w_aux > 0 for the head). The z MSE weighs
    # every standardised channel alike; this weighs them by what they do to the skeleton, above all where it travels
    w_aux_pos: float = 0.0
    # the pose part of that error once more (each frame's joint centroid removed from both skeletons), weight
    # w_aux_pose (0: off; needs w_aux > 0). The whole error is the pose's plus the travel's, and on these clips the
    # travel's is several times the pose's, so the pose gets a small share of the head's gradient without it
    w_aux_pose: float = 0.0
    # encoder=keypoints: the detections' squared distance (normalised image units) from the joints' true image
    # positions, over frames with video and joints inside the frame, weight w_keypoints (0: learnt from the other
    # losses alone). Needs videos with a recorded camera
    w_keypoints: float = 0.0
    # sampling
    sampler: str = "heun"  # euler or heun
    sample_steps: int = 8
    # scale of the starting noise: 1 samples p(z | video, rig); 0 integrates from the noise's mean, a deterministic
    # single guess (the seed then has no effect), which beats a sample on MPJPE when the video leaves doubt
    temperature: float = 1.0


def zero_motion(skel: dict, frames: int = 1) -> dict:
    """A batch-contract batch of the rigs in ``skel`` holding still at their rest pose for ``frames`` frames."""
    b, j = skel["parents"].shape
    dev = skel["rest_positions"].device
    rot = torch.zeros(b, frames, j, 4, device=dev)
    rot[..., 0] = 1.0
    keys = ("parents", "rest_rotations", "rest_positions", "joint_mask", "neighbour_mask", "depth")
    out = {k: skel[k] for k in keys if k in skel}
    out.update(
        rotations=rot,
        offsets=torch.zeros(b, frames, j, 3, device=dev),
        frame_mask=torch.ones(b, frames, dtype=torch.bool, device=dev),
    )
    return out


class TopoCapFlow(nn.Module):
    """Latent flow model with its frozen CVAE; see the module docstring."""

    def __init__(self, cfg: FlowConfig):
        super().__init__()
        if not cfg.cvae_config:
            if not cfg.cvae_checkpoint:
                raise ValueError("the flow model needs a trained CVAE: set model.cvae_checkpoint=RUN_FOLDER")
            from ..checkpoint import read

            meta, _ = read(cfg.cvae_checkpoint)
            if meta["model_name"] != "cvae":
                raise ValueError(f"{cfg.cvae_checkpoint}: holds a {meta['model_name']} model, not a CVAE")
            cfg.cvae_config = dict(meta["model_config"])
        from ..config import config_from_dict
        from ..cvae import CVAEConfig

        self.cfg = cfg
        ccfg = config_from_dict(CVAEConfig, cfg.cvae_config)
        self.cvae = GraphCVAE(ccfg).requires_grad_(False)
        self.encoder = build_encoder(
            cfg.encoder,
            cfg.grid,
            cfg.encoder_width,
            cfg.encoder_path,
            cfg.encoder_keypoints,
            cfg.encoder_depth,
            cfg.joint_depth,
            ccfg.dim,
            cfg.joint_relations,
            cfg.joint_noise_px * 2.0 / cfg.image_size,
        )
        if self.encoder.reads != "frames" and cfg.cached_features:
            raise ValueError(
                f"cached_features: the {cfg.encoder!r} encoder reads the clips' rigs or joints, which "
                "cached features do not hold"
            )
        if cfg.w_keypoints > 0 and self.encoder.reads != "frames_and_rig":
            raise ValueError(
                f"w_keypoints supervises the keypoint encoder's detections: it needs encoder=keypoints, "
                f"not {cfg.encoder!r}"
            )
        if self.encoder.frozen:
            self.encoder.requires_grad_(False)
        self.refiner = ContextRefiner(
            self.encoder.out_dim,
            cfg.dim,
            self.encoder.tokens,
            cfg.context_layers,
            cfg.heads,
            cfg.mlp_ratio,
            cfg.dropout,
        )
        self.skel_proj = nn.Sequential(nn.LayerNorm(ccfg.latent_dim), nn.Linear(ccfg.latent_dim, cfg.dim))
        self.dit = LatentDiT(
            ccfg.latent_dim, ccfg.num_latents, cfg.dim, cfg.depth, cfg.heads, cfg.mlp_ratio, cfg.dropout
        )
        for name in ("keyframe_warmup", "keyframe_ramp", "keyframe_dense"):
            if not 0.0 <= getattr(cfg, name) <= 1.0:
                raise ValueError(f"{name} is a fraction, in [0, 1]: {getattr(cfg, name)}")
        self.aux_head = None
        for name in ("w_aux_pos", "w_aux_pose"):
            if getattr(cfg, name) > 0 and cfg.w_aux <= 0:
                raise ValueError(
                    f"{name}={getattr(cfg, name)} decodes the regression head's reading: it needs w_aux > 0"
                )
        if cfg.w_aux > 0:
            out = ccfg.num_latents * ccfg.latent_dim
            self.aux_head = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, out))
        self.register_buffer("z_mean", torch.zeros(ccfg.latent_dim))
        self.register_buffer("z_std", torch.ones(ccfg.latent_dim))

    def train(self, mode: bool = True):
        super().train(mode)
        self.cvae.eval()  # frozen
        return self

    # ---- the motion's frame ----
    def in_heading_frame(self, batch: dict) -> dict:
        """``batch`` with its rigs turned into their video's camera heading frame (:mod:`.heading`): what the
        frozen CVAE encodes and decodes on. A batch without ``camera_yaw`` (a video whose camera is unknown) is
        taken as seen by a camera looking down -Z (the rigs as they are)."""
        if "camera_yaw" not in batch:
            return batch
        from .heading import turn_rig

        return turn_rig(batch, batch["camera_yaw"])

    @torch.no_grad()
    def rig_tokens(self, batch: dict) -> dict:
        """The frozen CVAE's structural tokens of the batch's rigs in the heading frame
        (:meth:`topocap_model.cvae.GraphCVAE.skeleton_tokens`: ``query (B, J, Ds)`` says which joint is which,
        ``scale`` the rest extent): what the keypoint encoder and the joints diagnostic are told."""
        return self.cvae.skeleton_tokens(self.in_heading_frame(batch))

    # ---- conditioning ----
    def visual_tokens(self, batch: dict, extras: dict | None = None) -> torch.Tensor:
        """``(B, T, P, C)`` tokens of the batch's frames (or its precomputed ``features``). With the keypoint
        encoder, ``extras`` (a dict, when given) gets its detections: ``keypoints (B, T, J, 4)``."""
        if self.encoder.reads == "joints":
            return self.joint_tokens(batch)
        if "features" in batch:
            return batch["features"].float()
        frames = batch["frames"]  # (B, T, H, W, 3) uint8
        b, t = frames.shape[:2]
        x = frames_to_tensor(frames.flatten(0, 1), self.cfg.image_size)  # (BT, 3, S, S)
        if self.encoder.reads == "frames_and_rig":
            per_clip = (self.rig_tokens(batch)["query"], batch["joint_mask"], batch["parents"])
            tokens, kp = self.encoder(x, *(v.repeat_interleave(t, 0) for v in per_clip))
            if extras is not None:
                extras["keypoints"] = kp.unflatten(0, (b, t))  # (B, T, J, 4)
            return tokens.unflatten(0, (b, t))
        return self.encoder(x).unflatten(0, (b, t))  # (B, T, P, C)

    def joint_tokens(self, batch: dict) -> torch.Tensor:
        """``(B, T, P, C)`` tokens of the batch's true joints as its videos' cameras see them (``encoder=joints``,
        :mod:`topocap_model.visual.joints`): ``joints_camera (B, T, J, 3)`` and ``focal (B,)`` from a loader
        with ``joints=True``; which joint is which from the frozen CVAE's structural tokens of the rig in the
        heading frame."""
        if "joints_camera" not in batch or "focal" not in batch:
            raise ValueError(
                "this flow model reads the clips' true joints (model.encoder=joints, a diagnostic), "
                "not video frames: the batch needs joints_camera and focal (a video loader with "
                "joints=True, on videos with a recorded camera): not a user's video"
            )
        cam = batch["joints_camera"].float()  # (B, T, J, 3)
        b, t, j, _ = cam.shape
        sk = self.rig_tokens(batch)
        valid = batch["frame_mask"][:, :, None] & batch["joint_mask"][:, None]  # (B, T, J)
        # reference: the window's first root position
        per_clip = (batch["focal"].float(), cam[:, 0, 0], sk["scale"], sk["query"], batch["parents"])
        tokens = self.encoder(cam.flatten(0, 1), valid.flatten(0, 1), *(x.repeat_interleave(t, 0) for x in per_clip))
        return tokens.unflatten(0, (b, t))  # (B, T, P, C)

    @torch.no_grad()
    def skeleton_context(self, skel: dict) -> torch.Tensor:
        """Canonical structural injection: ``C_skel (B, L, d)``, the CVAE encoding of the rig at rest."""
        mu, _ = self.cvae.encode(zero_motion(skel))  # (B, 1, L, d)
        return mu[:, 0]

    def condition(self, batch: dict, visible: torch.Tensor, extras: dict | None = None) -> dict:
        """The DiT's conditioning tokens ``(B, T*P + L, D)``, their mask, and the frame mask (``extras``: as in
        :meth:`visual_tokens`)."""
        fm = batch["frame_mask"]
        ctx, cmask = self.refiner(self.visual_tokens(batch, extras), visible & fm, fm)  # (B, T*P, D), (B, T*P)
        skel = self.skel_proj(self.skeleton_context(self.in_heading_frame(batch)))  # (B, L, D)
        smask = torch.ones(skel.shape[:2], dtype=torch.bool, device=skel.device)
        return {"context": torch.cat([ctx, skel], 1), "context_mask": torch.cat([cmask, smask], 1), "frame_mask": fm}

    def frame_context(self, cond: dict) -> torch.Tensor:
        """The refined visual tokens of :meth:`condition`'s output, per frame: ``(B, T, P, D)`` (the context
        without its structural tokens)."""
        n = self.cvae.cfg.num_latents
        return cond["context"][:, : cond["context"].shape[1] - n].unflatten(1, (cond["frame_mask"].shape[1], -1))

    def regress_from_context(self, cond: dict) -> torch.Tensor:
        """The auxiliary head's standardised z ``(B, T, L, d)`` from :meth:`condition`'s output (its visual part:
        the refined tokens of each frame, averaged over the frame's patches)."""
        if self.aux_head is None:
            raise ValueError("this flow model has no regression head (trained with model.w_aux=0)")
        frames = self.frame_context(cond).mean(2)  # (B, T, D)
        return self.aux_head(frames).unflatten(-1, (self.cvae.cfg.num_latents, self.cvae.cfg.latent_dim))

    @torch.no_grad()
    def regress(self, batch: dict, stride: int = 1, cond: dict | None = None) -> torch.Tensor:
        """z ``(B, T, L, d)`` (CVAE scale) read from the video by the auxiliary head, with no sampling.

        ``cond``: :meth:`conditioning` of the batch at ``stride`` when already computed."""
        cond = self.conditioning(batch, stride) if cond is None else cond
        return self.regress_from_context(cond) * self.z_std + self.z_mean

    def conditioning(self, batch: dict, stride: int = 1) -> dict:
        """:meth:`condition` with evidence every ``stride``-th frame: what :meth:`sample` and :meth:`regress`
        use, computed once when both read the same batch."""
        return self.condition(batch, self.visible_frames(batch, stride))

    def visible_frames(self, batch: dict, stride: int | torch.Tensor = 1) -> torch.Tensor:
        """``(B, T)`` True where frame evidence is given: video frames present, every ``stride``-th frame."""
        fm = batch["frame_mask"]
        t = torch.arange(fm.shape[1], device=fm.device)
        stride = torch.as_tensor(stride, device=fm.device).view(-1, 1)  # (B|1, 1)
        vis = fm & (t[None] % stride == 0)
        if "video_mask" in batch:
            vis = vis & batch["video_mask"]
        return vis

    # ---- latents ----
    @torch.no_grad()
    def target_latent(self, batch: dict) -> torch.Tensor:
        """The standardised CVAE mean ``(B, T, L, d)`` of the batch's motion (the flow's data point x1)."""
        mu, _ = self.cvae.encode(self.in_heading_frame(batch))
        return (mu - self.z_mean) / self.z_std

    def velocity(self, x, t, context, context_mask, frame_mask):
        return self.dit(x, t, context, context_mask, frame_mask)

    @torch.no_grad()
    def sample(
        self,
        batch: dict,
        stride: int = 1,
        steps: int | None = None,
        method: str | None = None,
        seed: int = 0,
        temperature: float | None = None,
        cond: dict | None = None,
    ) -> torch.Tensor:
        """z ``(B, T, L, d)`` (CVAE scale) for the batch's video and rigs; deterministic for ``seed``.

        ``temperature`` (default: the config's) scales the starting noise (see :class:`FlowConfig`).
        ``cond``: :meth:`conditioning` of the batch at ``stride`` when already computed."""
        tau = self.cfg.temperature if temperature is None else float(temperature)
        if tau < 0:
            raise ValueError(f"temperature must be >= 0, got {tau}")
        cond = self.conditioning(batch, stride) if cond is None else cond
        b, t = batch["frame_mask"].shape
        shape = (b, t, self.cvae.cfg.num_latents, self.cvae.cfg.latent_dim)
        x0 = initial_noise(shape, seed, device=self.z_mean.device) * tau
        x1 = solve(self.velocity, x0, steps or self.cfg.sample_steps, method or self.cfg.sampler, **cond)
        return x1 * self.z_std + self.z_mean

    @torch.no_grad()
    def decode(self, z: torch.Tensor, batch: dict, root_shift: torch.Tensor | None = None) -> dict:
        """Motion of z on the batch's rigs: the CVAE decoder's output plus ``offsets_m`` in metres.

        ``root_shift (B, 3)`` (normalised) places the root at the first frame; None starts it at the rest root.
        z is decoded on the rigs turned into the heading frame, and the local rotations and offsets it gives
        apply to the rigs as they are (:mod:`.heading`), so the motion comes out in the world frame;
        ``global_pos`` stays in the heading frame.
        """
        out = self.cvae.decode(z, self.in_heading_frame(batch), batch["frame_mask"])
        off = out["local_off"].clone()
        if root_shift is not None:
            off[:, :, 0] = off[:, :, 0] + root_shift[:, None]
        out["offsets_m"] = off * out["scale"][:, None, None, None]  # (B, T, J, 3)
        return out

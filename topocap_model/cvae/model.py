"""The TopoCap stage-I Graph CVAE (the paper's Sec. 4.3): any skeleton's motion to z (B, T, L, d) and back.

Encoder: per-frame joint tokens from the local rotation (6D), elastic offset and rest position, plus a
structural role embedding; blocks of neighbour-restricted graph attention, temporal attention per joint and
an MLP. Bottleneck: per frame, L learnable queries cross-attend to the joints (Perceiver), then
self-attention among the latents; heads give mean and log-variance of z. Decoder: structural queries of the
target skeleton (role embedding and rest geometry, no motion) cross-attend to z of their frame, then graph
and temporal attention; heads predict global positions and orientations, and the analytic IK gives (r̂, ô).
With ``global_first=False`` (the Table 3 ablation) the heads predict (r, o) and FK gives the globals.

Everything is in the normalised frame of :mod:`topocap_model.structure` (rest root at the origin, rest
extent 1); :meth:`GraphCVAE.forward` returns local offsets back in metres.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import torch
from torch import nn

from .. import kinematics as K
from .. import rotations as R
from ..attention import AttnBlock, FFBlock, prepare_mask, xavier_linears
from ..structure import log_bucket, normalisation, structural_features

_IDENT_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


@dataclass
class CVAEConfig:
    dim: int = 128  # token width D
    heads: int = 4
    enc_layers: int = 2  # encoder blocks (graph + temporal + MLP each)
    latent_layers: int = 1  # self-attention blocks among the L latents of a frame
    dec_layers: int = 2  # decoder blocks (cross to z + graph + temporal + MLP each)
    num_latents: int = 8  # L, fixed whatever the skeleton
    latent_dim: int = 32  # d of z
    mlp_ratio: float = 2.0
    dropout: float = 0.0
    role_buckets: int = 32  # embedding rows per structural descriptor (larger values clamp)
    max_frames: int = 512  # longest window the sinusoidal frame code is laid out for (longer still works)
    global_first: bool = True  # False: "w/o absolute decoding" ablation (predict r, o; FK gives globals)
    temporal_attention: bool = True  # False: "w/o temporal attention" ablation
    # Root-trajectory head: a per-frame translation of the whole skeleton, read from z of that frame and
    # scaled by root_scale (rest extents), added to every joint's global position (global_first) or to the
    # root's offset; zero-initialised, so an untrained decoder still outputs the rest pose.
    root_head: bool = False
    root_scale: float = 1.0
    # Where the decoded root's placement comes from when the input motion is known (reconstruction, retargeting):
    # "input": the decoded body is moved rigidly, frame by frame, so that its root has the input's position and
    # orientation (the trajectory and the first frame's placement pass through; the model reconstructs the pose
    # about the root, as the paper's model, which leaves global trajectories out, does); "position": only the
    # root's position passes through; "decoded": the root as decoded (root head, z). Decoding without an input
    # motion (the flow model's samples) always takes the decoded root, so a CVAE meant to be the flow model's
    # frozen decoder of travelling motion is trained with "decoded" and root_head (the root head gets no gradient
    # otherwise).
    root_motion: str = "input"
    # The pose the decoder's heads displace: "rest" (a zero output is the rest pose) or "first_frame" (a zero
    # output holds the input window's first frame; the decoder's queries see that frame's pose, so the heads
    # predict each joint's change since it). With "first_frame", a decode without an input motion (retargeting
    # onto another rig, the flow model's samples) starts from the rest pose, and reference_dropout is the
    # fraction of training windows decoded that way so the model learns both.
    reference: str = "rest"
    reference_dropout: float = 0.0
    # Encoder inputs in the world-aligned frame: the local rotation conjugated by the rest orientation
    # (m r m⁻¹) and the offset rotated by it (m o), instead of both in the joint's own rest frame. The
    # decoder's targets are world-frame deltas of the rest pose (global rotation m* m⁻¹ = product of the
    # ancestors' m r m⁻¹; the root's travel = m o), so the encoder need not learn to undo arbitrary rest
    # orientations (generated rigs draw them at random).
    world_inputs: bool = False
    # Initialisation of the encoder's z head: mean weights ~ N(0, mu_init_std²), log-variance bias logvar_init.
    # With the defaults (1e-3, 0) the reparameterisation noise (std 1) drowns the mean at the start and, at CPU
    # budgets, the encoder's output stays constant (the decoder learns to ignore z); the CPU recipe starts
    # with an informative mean and little noise instead.
    mu_init_std: float = 1e-3
    logvar_init: float = 0.0
    # loss weights (losses.py); velocity_loss False is the "w/o velocity loss" ablation
    w_pos: float = 1.0  # MSE on normalised global positions
    w_rot: float = 0.5  # MSE on global rotation matrices
    w_quat: float = 0.5  # 1 - <q, q̂>^2 on global orientations
    w_local: float = 0.1  # MSE on local rotation matrices and normalised offsets (both variants)
    w_vel: float = 1.0
    w_acc: float = 0.5
    w_kl: float = 1e-4
    velocity_loss: bool = True
    # training only (they change no weight's shape, so a stored config loads whatever they were):
    # torch.compile of the forward + loss with static shapes; joints are padded to a multiple of
    # compile_joint_bucket so that a run compiles once per bucket (docs/topocap.md, "The Graph CVAE")
    compile: bool = False
    compile_joint_bucket: int = 8
    # motion augmentation of the training windows (mobjaverse.augment.MotionAugment): e.g.
    # {mirror: 0.5, yaw_degrees: 180, speed: [0.8, 1.25], prune: 0.5, graft: 0.5}; empty = none
    augment: dict = field(default_factory=dict)


ROOT_MOTIONS = ("input", "position", "decoded")
REFERENCES = ("rest", "first_frame")


def frame_code(t: int, dim: int, device, dtype) -> torch.Tensor:
    """Sinusoidal code ``(T, dim)`` of the frame index within the window (cached: do not modify it in place)."""
    if torch.compiler.is_compiling():  # a compiled graph folds it into a constant; no cache to trace through
        return _frame_code(t, dim, device, dtype)
    return _cached_frame_code(t, dim, device, dtype)


def _frame_code(t: int, dim: int, device, dtype) -> torch.Tensor:
    pos = torch.arange(t, device=device, dtype=torch.float32)[:, None]
    freq = torch.exp(-math.log(10000.0) * torch.arange(0, dim, 2, device=device, dtype=torch.float32) / dim)
    code = torch.zeros(t, dim, device=device)
    code[:, 0::2] = torch.sin(pos * freq)
    code[:, 1::2] = torch.cos(pos * freq[: dim // 2])
    return code.to(dtype)


_cached_frame_code = functools.lru_cache(maxsize=64)(_frame_code)


def root_shift(batch: dict, sk: dict) -> torch.Tensor:
    """``(B, 3)`` the root's elastic offset at the window's first frame, normalised.

    The model sees each window relative to where its root starts (the trajectory, not the absolute place
    in the scene): it is subtracted from the root's offsets before encoding and from the targets.
    """
    return batch["offsets"][:, 0, 0] / sk["scale"][:, None]


def normalised_offsets(offsets: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Offsets ``(B, T, J, 3)`` divided by the rest extent, the root's first-frame offset removed."""
    off = offsets / scale[:, None, None, None]
    root = off[:, :, :1] - shift[:, None, None]
    return torch.cat([root, off[:, :, 1:]], 2)


class DecoderOutputs(dict):
    """The decoder's outputs: a dict whose quaternion entries ``global_rot``/``local_rot`` are computed from the
    rotation matrices ``global_mat``/``local_mat`` on first access (then stored).

    The training loss works on the matrices, so a training step never pays for the conversion; evaluation,
    retargeting and any other reader get the quaternions as if they were plain entries.
    """

    _FROM = {"global_rot": "global_mat", "local_rot": "local_mat"}

    def __missing__(self, key):
        src = self._FROM.get(key)
        if src is None or not dict.__contains__(self, src):
            raise KeyError(key)
        value = R.from_matrix(self[src])  # (..., 4), w >= 0
        self[key] = value
        return value

    def __contains__(self, key) -> bool:
        return dict.__contains__(self, key) or (key in self._FROM and dict.__contains__(self, self._FROM[key]))

    def get(self, key, default=None):
        return self[key] if key in self else default


class RoleEmbedding(nn.Module):
    """Learned embedding of a joint's structural role (independent of joint index and names)."""

    def __init__(self, cfg: CVAEConfig):
        super().__init__()
        n = cfg.role_buckets
        self.depth = nn.Embedding(n, cfg.dim)
        self.degree = nn.Embedding(n, cfg.dim)
        self.size = nn.Embedding(n, cfg.dim)  # log2-bucketed subtree size
        self.height = nn.Embedding(n, cfg.dim)
        self.leaf = nn.Embedding(2, cfg.dim)
        self.n = n

    def forward(self, feats: dict) -> torch.Tensor:
        c = lambda x: x.clamp(0, self.n - 1)  # noqa: E731
        size = log_bucket(feats["size"], self.n)
        return (
            self.depth(c(feats["depth"]))
            + self.degree(c(feats["degree"]))
            + self.size(size)
            + self.height(c(feats["height"]))
            + self.leaf(feats["leaf"])
        )  # # (B, J, D)


class SpatioTemporalBlock(nn.Module):
    """Optional cross-attention to per-frame context, graph attention over neighbours, temporal attention, MLP."""

    def __init__(self, cfg: CVAEConfig, cross: bool = False):
        super().__init__()
        self.cross = AttnBlock(cfg.dim, cfg.heads, cfg.dim, cfg.dropout) if cross else None
        self.graph = AttnBlock(cfg.dim, cfg.heads, dropout=cfg.dropout)
        self.temporal = AttnBlock(cfg.dim, cfg.heads, dropout=cfg.dropout) if cfg.temporal_attention else None
        self.ff = FFBlock(cfg.dim, cfg.mlp_ratio, cfg.dropout)

    def forward(self, x, role, neighbour_mask, frame_mask, context=None, masks=None):
        """``x (B, T, J, D)``, ``role (B, J, D)``, ``context (B, T, L, D)``; ``masks``: :func:`block_masks` (else
        built here from ``neighbour_mask (B, J, J)`` and ``frame_mask (B, T)``)."""
        b, t, j, d = x.shape
        graph_mask, time_mask = block_masks(neighbour_mask, frame_mask, t, j) if masks is None else masks
        x = x + role[:, None]  # the paper's + P_i at every layer
        h = x.reshape(b * t, j, d)  # (BT, J, D)
        if self.cross is not None:
            h = self.cross(h, context.reshape(b * t, -1, d))  # (BT, J, D)
        h = self.graph(h, mask=graph_mask)  # (BT, J, D)
        if self.temporal is not None:
            h = h.view(b, t, j, d).transpose(1, 2).reshape(b * j, t, d)  # (BJ, T, D)
            h = self.temporal(h, mask=time_mask)  # (BJ, T, D)
            h = h.view(b, j, t, d).transpose(1, 2).reshape(b * t, j, d)  # (BT, J, D)
        return self.ff(h).view(b, t, j, d)  # (B, T, J, D)


def block_masks(neighbour_mask: torch.Tensor, frame_mask: torch.Tensor, t: int, j: int):
    """The attention masks of a :class:`SpatioTemporalBlock`, built once per pass and shared by all blocks
    (as :class:`~topocap_model.attention.PreparedMask`): graph ``(B*T, J, J)`` (neighbours only) and temporal
    ``(B*J, 1, T)`` (real frames only)."""
    b = neighbour_mask.shape[0]
    graph = neighbour_mask[:, None].expand(b, t, j, j).reshape(b * t, j, j)
    time = frame_mask[:, None, None].expand(b, j, 1, t).reshape(b * j, 1, t)
    return prepare_mask(graph, b * t), prepare_mask(time, b * j)


class GraphCVAE(nn.Module):
    """Topology-agnostic motion VAE; see the module docstring."""

    def __init__(self, cfg: CVAEConfig):
        super().__init__()
        if cfg.root_motion not in ROOT_MOTIONS:
            raise ValueError(f"model.root_motion must be one of {list(ROOT_MOTIONS)}, got {cfg.root_motion!r}")
        if cfg.reference not in REFERENCES:
            raise ValueError(f"model.reference must be one of {list(REFERENCES)}, got {cfg.reference!r}")
        if cfg.reference != "rest" and not cfg.global_first:
            raise ValueError("model.reference=first_frame needs model.global_first=true (the heads displace globals)")
        if not 0.0 <= cfg.reference_dropout <= 1.0:
            raise ValueError(f"model.reference_dropout must be in [0, 1], got {cfg.reference_dropout!r}")
        self.cfg = cfg
        d = cfg.dim
        self.role = RoleEmbedding(cfg)
        self.joint_in = nn.Linear(6 + 3 + 3, d)  # local rotation 6D, offset, rest position
        self.skel_in = nn.Sequential(nn.Linear(3 + 6 + 3, d), nn.GELU(), nn.Linear(d, d))  # rest pos, rest 6D, bone
        self.encoder = nn.ModuleList(SpatioTemporalBlock(cfg) for _ in range(cfg.enc_layers))
        self.latent_queries = nn.Parameter(torch.randn(cfg.num_latents, d) * 0.02)
        self.perceiver = AttnBlock(d, cfg.heads, d, cfg.dropout)
        self.latent_blocks = nn.ModuleList(
            nn.ModuleList([AttnBlock(d, cfg.heads, dropout=cfg.dropout), FFBlock(d, cfg.mlp_ratio, cfg.dropout)])
            for _ in range(cfg.latent_layers)
        )
        self.enc_norm = nn.LayerNorm(d)
        self.to_stats = nn.Linear(d, 2 * cfg.latent_dim)  # mean, log-variance
        self.from_z = nn.Linear(cfg.latent_dim, d)
        self.decoder = nn.ModuleList(SpatioTemporalBlock(cfg, cross=True) for _ in range(cfg.dec_layers))
        self.dec_norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, 3 + 6)  # position (global or offset) and rotation 6D (global or local)
        self.root_out = nn.Linear(cfg.num_latents * cfg.latent_dim, 3) if cfg.root_head else None
        # the reference pose seen by the decoder's queries: world-frame change from the rest (6D), displacement,
        # and whether it is the input's first frame (1) or the rest pose (0)
        self.ref_in = nn.Linear(6 + 3 + 1, d) if cfg.reference != "rest" else None
        self.initialize_weights()

    def initialize_weights(self):
        xavier_linears(self)
        # Zero heads: the decoder starts at the rest pose, z starts at the prior's mean with small variance.
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        if self.root_out is not None:
            nn.init.zeros_(self.root_out.weight)
            nn.init.zeros_(self.root_out.bias)
        nn.init.normal_(self.to_stats.weight, std=self.cfg.mu_init_std)
        nn.init.zeros_(self.to_stats.bias)
        if self.cfg.mu_init_std != 1e-3 or self.cfg.logvar_init != 0.0:  # (the defaults draw as before)
            nn.init.normal_(self.to_stats.weight[self.cfg.latent_dim :], std=1e-3)  # log-variance half
            nn.init.constant_(self.to_stats.bias[self.cfg.latent_dim :], self.cfg.logvar_init)

    # ---- skeleton side (shared by encoder and decoder) ----
    def skeleton_tokens(self, skel: dict) -> dict:
        """Normalised rest geometry and structural embeddings of a batch's skeletons."""
        mask = skel["joint_mask"]
        centre, scale = normalisation(skel["rest_positions"], mask)  # (B, 3), (B,)
        rest_pos = torch.where(mask[..., None], (skel["rest_positions"] - centre[:, None]) / scale[:, None, None], 0)
        m_f, p_f = K.parent_rest(skel["parents"], skel["rest_rotations"], rest_pos)
        bone = torch.where((skel["parents"] >= 0)[..., None], rest_pos - p_f, 0)  # (B, J, 3)
        feats = structural_features(skel["parents"], mask, skel.get("depth"))
        role = self.role(feats)  # (B, J, D)
        geo = torch.cat([rest_pos, R.quat_to_6d(skel["rest_rotations"]), bone], -1)  # (B, J, 12)
        return {
            "centre": centre,
            "scale": scale,
            "rest_pos": rest_pos,
            "role": role,
            "query": role + self.skel_in(geo),
        }

    # ---- encoder ----
    def motion_inputs(self, batch: dict, sk: dict | None = None) -> torch.Tensor:
        """The encoder's per-joint motion input ``(B, T, J, 9)``: each joint's local rotation in 6D and its offset
        normalised (rest extent 1, the window's first root position removed); with ``world_inputs`` both turned
        by the joint's rest rotation."""
        sk = self.skeleton_tokens(batch) if sk is None else sk
        offs = normalised_offsets(batch["offsets"], sk["scale"], root_shift(batch, sk))  # (B, T, J, 3)
        rot = batch["rotations"]
        if self.cfg.world_inputs:
            rr = batch["rest_rotations"][:, None]  # (B, 1, J, 4)
            rot, offs = R.mul(R.mul(rr, rot), R.conj(rr)), R.rotate(rr, offs)
        return torch.cat([R.quat_to_6d(rot), offs], -1)

    def encode(self, batch: dict, sk: dict | None = None, motion: torch.Tensor | None = None):
        """Mean and log-variance of z, each ``(B, T, L, d)``.

        ``motion``: a per-joint motion input ``(B, T, J, 9)`` (the form of :meth:`motion_inputs`) to encode on the
        batch's rigs in place of the batch's own motion."""
        sk = self.skeleton_tokens(batch) if sk is None else sk
        motion = self.motion_inputs(batch, sk) if motion is None else motion
        b, t, j, _ = motion.shape
        feat = torch.cat([motion, sk["rest_pos"][:, None].expand(b, t, j, 3)], -1)
        x = self.joint_in(feat) + frame_code(t, self.cfg.dim, feat.device, feat.dtype)[None, :, None]  # (B, T, J, D)
        masks = block_masks(batch["neighbour_mask"], batch["frame_mask"], t, j)
        for blk in self.encoder:
            x = blk(x, sk["role"], batch["neighbour_mask"], batch["frame_mask"], masks=masks)  # (B, T, J, D)
        h = x.reshape(b * t, j, -1)  # (BT, J, D)
        lat = self.latent_queries[None].expand(b * t, -1, -1)  # (BT, L, D)
        jm = prepare_mask(batch["joint_mask"][:, None, None].expand(b, t, 1, j).reshape(b * t, 1, j), b * t)
        lat = self.perceiver(lat, h, mask=jm)  # (BT, L, D)
        for attn, ff in self.latent_blocks:
            lat = ff(attn(lat))  # (BT, L, D)
        stats = self.to_stats(self.enc_norm(lat))  # (BT, L, 2d)
        mu, logvar = stats.view(b, t, stats.shape[1], 2, -1).unbind(3)  # 2 x (B, T, L, d)
        return mu, logvar.clamp(-10.0, 10.0)

    def input_root(self, batch: dict, sk: dict | None = None) -> dict | None:
        """The input's root motion in the world-aligned, normalised frame, for :meth:`decode`'s ``root``; None when
        ``cfg.root_motion`` is "decoded".

        ``rot (B, T, 3, 3)``: the root's global rotation relative to its rest orientation (``m r m⁻¹``);
        ``disp (B, T, 3)``: the root's displacement from its rest position (``m o``, in rest extents, the
        window's first-frame root offset removed). Both are free of the rig's rest frame, so the same motion
        can be placed on another skeleton's root (retargeting).
        """
        if self.cfg.root_motion == "decoded":
            return None
        sk = self.skeleton_tokens(batch) if sk is None else sk
        off = normalised_offsets(batch["offsets"][:, :, :1], sk["scale"], root_shift(batch, sk))[:, :, 0]  # (B, T, 3)
        m = batch["rest_rotations"][:, None, 0]  # (B, 1, 4)
        rot = R.mul(R.mul(m, batch["rotations"][:, :, 0]), R.conj(m))  # (B, T, 4)
        return {"rot": R.to_matrix(rot).float(), "disp": R.rotate(m, off).float()}

    def _root_placement(self, root: dict, rr_root: torch.Tensor, rp_root: torch.Tensor):
        """The root's global rotation ``(B, T, 3, 3)`` and position ``(B, T, 3)`` on skeletons with root rest
        rotation ``rr_root (B, 4)`` and normalised rest position ``rp_root (B, 3)`` of :meth:`input_root`'s
        ``root``."""
        return root["rot"] @ R.to_matrix(rr_root)[:, None], rp_root[:, None] + root["disp"]

    def reference_pose(self, batch: dict, sk: dict | None = None) -> dict | None:
        """The input window's first frame as the decoder's reference (``cfg.reference == "first_frame"``), else
        None: global rotations ``mat (B, J, 3, 3)`` and normalised positions ``pos (B, J, 3)`` by FK, in the frame of
        the training targets (the window's first root offset removed)."""
        if self.cfg.reference == "rest":
            return None
        sk = self.skeleton_tokens(batch) if sk is None else sk
        off = normalised_offsets(batch["offsets"][:, :1], sk["scale"], root_shift(batch, sk))  # (B, 1, J, 3)
        rot = batch["rotations"][:, :1]
        g_rot, g_pos = K.forward_doubling(batch["parents"], batch["rest_rotations"], sk["rest_pos"], rot, off)
        return {"mat": R.to_matrix(g_rot[:, 0]).float(), "pos": g_pos[:, 0].float()}

    def _reference_frame(self, reference: dict | None, rr: torch.Tensor, rp: torch.Tensor):
        """Base rotations ``(B, J, 3, 3)`` and positions ``(B, J, 3)`` the heads displace, whether each window
        decodes from its first frame ``held (B,)``, and the query features ``(B, J, 10)`` of the base (``ref_in``'s
        input): the reference pose where a window has one (and, in training, keeps it: ``reference["keep"]``),
        else the rest."""
        rest_mat = R.to_matrix(rr).float()
        if reference is None:
            held = torch.zeros(rp.shape[0], dtype=torch.bool, device=rp.device)
            base_mat, base_pos = rest_mat, rp
        else:
            keep = reference.get("keep")
            held = torch.ones(rp.shape[0], dtype=torch.bool, device=rp.device) if keep is None else keep
            base_mat = torch.where(held[:, None, None, None], reference["mat"], rest_mat)
            base_pos = torch.where(held[:, None, None], reference["pos"], rp)
        change = R.matrix_to_6d(base_mat @ rest_mat.transpose(-1, -2))  # (B, J, 6)
        flag = held.to(rp.dtype)[:, None, None].expand(-1, rp.shape[1], 1)
        return base_mat, base_pos, held, torch.cat([change, base_pos - rp, flag], -1)

    def reference_keep(self, b: int, device=None) -> torch.Tensor:
        """Training: which of ``b`` windows keep their reference (probability 1 - ``reference_dropout``), ``(B,)``."""
        return torch.rand(b, device=device) >= self.cfg.reference_dropout

    # ---- decoder ----
    def decode(
        self,
        z: torch.Tensor,
        skel: dict,
        frame_mask: torch.Tensor,
        sk: dict | None = None,
        root: dict | None = None,
        reference: dict | None = None,
    ) -> dict:
        """Motion of ``z (B, T, L, d)`` on the skeletons ``skel`` (batch-contract skeleton keys).

        ``root``: the input's root motion (:meth:`input_root`); with it the decoded root takes the input's
        placement as ``cfg.root_motion`` says (the decoded body moved rigidly with it, or only translated for
        "position"); None: the root as decoded. ``reference``: the pose the heads displace
        (:meth:`reference_pose`); None: the rest pose.

        Returns ``decoded_root (B, T, 3)`` (the root's normalised position as decoded, before any input
        placement: the training loss keeps it learning the travel, which decoding without an input motion
        needs), normalised ``global_pos (B, T, J, 3)``, ``global_rot (B, T, J, 4)``, ``local_rot`` and
        normalised ``local_off``, the rotations also as matrices ``global_mat``/``local_mat (B, T, J, 3, 3)``,
        plus ``centre``/``scale`` to undo the normalisation.
        """
        sk = self.skeleton_tokens(skel) if sk is None else sk
        b, t = z.shape[:2]
        j = skel["parents"].shape[1]
        ctx = self.from_z(z)  # (B, T, L, D)
        query = sk["query"]
        par, rr, rp = skel["parents"], skel["rest_rotations"], sk["rest_pos"]
        if self.ref_in is not None:
            base_mat, base_pos, held, ref_feat = self._reference_frame(reference, rr, rp)
            query = query + self.ref_in(ref_feat.to(query.dtype))
        elif reference is not None:
            raise ValueError("this model decodes from the rest pose (model.reference=rest): no reference pose")
        x = query[:, None].expand(b, t, j, -1) + frame_code(t, self.cfg.dim, z.device, z.dtype)[None, :, None]
        masks = block_masks(skel["neighbour_mask"], frame_mask, t, j)
        for blk in self.decoder:
            x = blk(x, sk["role"], skel["neighbour_mask"], frame_mask, context=ctx, masks=masks)  # (B, T, J, D)
        out = self.head(self.dec_norm(x)).float()  # (B, T, J, 9); geometry in float32 even under autocast
        d6 = out[..., 3:] + out.new_tensor(_IDENT_6D)  # zero output = identity rotation
        traj = self.root_trajectory(z)  # (B, T, 3) or None
        if self.cfg.global_first:
            # Rotation matrices throughout (a few batched 3x3 products instead of quaternion algebra);
            # quaternions only as outputs, which the training loss does not use.
            turn, disp = R.matrix_from_6d(d6), out[..., :3]  # (B, T, J, 3, 3), (B, T, J, 3)
            if self.ref_in is None:
                base_mat, base_pos = R.to_matrix(rr), rp
            else:  # from a first frame, the heads' change since frame 0: that frame is the reference exactly
                turn = torch.where(held[:, None, None, None, None], turn @ turn[:, :1].transpose(-1, -2), turn)
                disp = torch.where(held[:, None, None, None], disp - disp[:, :1], disp)
            g_mat = turn @ base_mat[:, None]  # (B, T, J, 3, 3) rotation of the base orientation
            g_pos = base_pos[:, None] + disp  # (B, T, J, 3) displacement of the base position
            if traj is not None:
                g_pos = g_pos + traj[:, :, None]  # the whole skeleton moves with the root
            free_root = g_pos[:, :, 0]  # (B, T, 3) the root as decoded
            if root is not None:
                g_mat, g_pos = self._place_body(root, rr[:, 0], rp[:, 0], g_mat, g_pos)
            l_mat, l_off = K.inverse_matrices(par, rr, rp, g_mat, g_pos)  # analytic IK
            return DecoderOutputs(
                decoded_root=free_root,
                global_pos=g_pos,
                local_off=l_off,
                global_mat=g_mat,
                local_mat=l_mat,
                centre=sk["centre"],
                scale=sk["scale"],
            )
        l_rot, l_off = R.quat_from_6d(d6), out[..., :3]
        if traj is not None:  # the root's offset lives in its rest frame: rotate the world translation into it
            root_traj = R.rotate(R.conj(rr[:, None, :1]), traj[:, :, None])  # (B, T, 1, 3)
            l_off = torch.cat([l_off[:, :, :1] + root_traj, l_off[:, :, 1:]], 2)
        free_root = rp[:, None, 0] + R.rotate(rr[:, None, 0], l_off[:, :, 0])  # (B, T, 3) the root as decoded
        if root is not None:  # the root's local motion is its global one: the input's, in the root's rest frame
            mi = R.conj(rr[:, None, :1])  # (B, 1, 1, 4)
            l_off = torch.cat([R.rotate(mi, root["disp"][:, :, None]), l_off[:, :, 1:]], 2)
            if self.cfg.root_motion == "input":
                r_in = R.mul(R.mul(mi, R.from_matrix(root["rot"])[:, :, None]), rr[:, None, :1])  # (B, T, 1, 4)
                l_rot = torch.cat([r_in, l_rot[:, :, 1:]], 2)
        g_rot, g_pos = K.forward_doubling(par, rr, rp, l_rot, l_off)
        return DecoderOutputs(
            decoded_root=free_root,
            global_pos=g_pos,
            global_rot=g_rot,
            local_rot=l_rot,
            local_off=l_off,
            global_mat=R.to_matrix(g_rot),
            local_mat=R.to_matrix(l_rot),
            centre=sk["centre"],
            scale=sk["scale"],
        )

    def _place_body(self, root: dict, rr_root, rp_root, g_mat, g_pos):
        """Decoded globals ``g_mat (B, T, J, 3, 3)``, ``g_pos (B, T, J, 3)`` moved per frame so that the root
        (joint 0) has the input's placement: rigidly ("input") or by a translation ("position")."""
        m_in, p_in = self._root_placement(root, rr_root, rp_root)
        rel = g_pos - g_pos[:, :, :1]  # (B, T, J, 3) about the decoded root
        if self.cfg.root_motion == "position":
            return g_mat, p_in[:, :, None] + rel
        c = (m_in @ g_mat[:, :, 0].transpose(-1, -2))[:, :, None]  # (B, T, 1, 3, 3) decoded root -> input root
        return c @ g_mat, p_in[:, :, None] + (c @ rel[..., None])[..., 0]

    def root_trajectory(self, z: torch.Tensor) -> torch.Tensor | None:
        """``(B, T, 3)`` translation of the skeleton per frame (normalised units) from ``z (B, T, L, d)``, or None
        without the root head."""
        if self.root_out is None:
            return None
        return self.cfg.root_scale * self.root_out(z.flatten(2)).float()

    def forward(
        self,
        batch: dict,
        sample: bool = True,
        noise: torch.Tensor | None = None,
        keep_reference: torch.Tensor | None = None,
    ) -> dict:
        """Encode, reparameterise (``sample``; with ``noise (B, T, L, d)`` when given, else drawn here) and decode
        on the same skeletons. ``keep_reference (B,)``: which windows decode from their reference pose (training
        with ``reference_dropout``; drawn here when None).

        ``offsets_m`` are the decoded local offsets in metres with the window's root shift restored, so
        ``FK(local_rot, offsets_m)`` on the batch's skeletons is the reconstruction in model space.
        """
        sk = self.skeleton_tokens(batch)
        mu, logvar = self.encode(batch, sk)
        if sample:
            z = mu + (torch.randn_like(mu) if noise is None else noise) * torch.exp(0.5 * logvar)  # (B, T, L, d)
        else:
            z = mu
        root = self.input_root(batch, sk)
        reference = self.reference_pose(batch, sk)
        if reference is not None and self.training and self.cfg.reference_dropout > 0:
            if keep_reference is None:
                keep_reference = self.reference_keep(mu.shape[0], mu.device)
            reference = {**reference, "keep": keep_reference}
        out = self.decode(z, batch, batch["frame_mask"], sk, root=root, reference=reference)
        shift = root_shift(batch, sk)  # (B, 3)
        out.update(mu=mu, logvar=logvar, z=z, root_shift=shift, placed=root is not None)
        off = out["local_off"].clone()
        off[:, :, 0] = off[:, :, 0] + shift[:, None]
        out["offsets_m"] = off * sk["scale"][:, None, None, None]  # (B, T, J, 3) metres
        return out


# ---- size presets (the CLI offers these names) ----
def cvae_smoke(**kw) -> CVAEConfig:
    return CVAEConfig(
        **{
            **dict(
                dim=32,
                heads=2,
                enc_layers=1,
                latent_layers=1,
                dec_layers=1,
                num_latents=4,
                latent_dim=8,
                mlp_ratio=2.0,
            ),
            **kw,
        }
    )


def cvae_small(**kw) -> CVAEConfig:
    return CVAEConfig(
        **{**dict(dim=64, heads=4, enc_layers=2, latent_layers=1, dec_layers=2, num_latents=8, latent_dim=16), **kw}
    )


def cvae_base(**kw) -> CVAEConfig:
    return CVAEConfig(**kw)


PRESETS = {"smoke": cvae_smoke, "small": cvae_small, "base": cvae_base}

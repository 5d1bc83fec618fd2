"""The flow model's registry entry: preparation, the training step and the data loader.

Training step (rectified flow): x1 = standardised CVAE mean of the window's motion, x0 ~ N(0, I),
t ~ logit-normal, x_t on the straight path; the DiT regresses the velocity x1 - x0 (MSE over real frames).
With ``w_aux > 0`` the auxiliary head also regresses x1 from the visual context (MSE, weight ``w_aux``), and with
``w_aux_pos > 0`` its reading is decoded by the frozen CVAE and the joint positions compared with the clip's
(:func:`decoded_position_error`, weight ``w_aux_pos``), and with ``w_aux_pose > 0`` the pose part of that error
(each frame's joint centroid removed) once more with weight ``w_aux_pose``. With ``w_keypoints > 0`` the keypoint
encoder's detections (:mod:`topocap_model.visual.keypoints`) are compared with the joints' true image positions in
every frame with video (weight ``w_keypoints``).
Every clip draws a keyframe stride from ``keyframe_strides`` (visual evidence every X frames) and each
frame's evidence is also hidden with probability ``frame_dropout``, once the first ``keyframe_warmup`` of the
training budget, which shows every frame, is over (:func:`keyframe_schedule`).

Preparation before a fresh start: load the frozen CVAE's weights from ``cvae_checkpoint`` and measure the
per-channel mean and deviation of its latent means on up to 8 training batches.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import torch

from ..spec import EvalOptions, ModelSpec
from .data import make_video_loader
from .model import FlowConfig, TopoCapFlow
from .path import RectifiedFlowPath

log = logging.getLogger(__name__)


def flow_smoke(**kw) -> FlowConfig:
    return FlowConfig(
        **{
            **dict(
                dim=32,
                heads=2,
                depth=2,
                context_layers=1,
                mlp_ratio=2.0,
                encoder_width=32,
                grid=2,
                image_size=32,
                sample_steps=4,
            ),
            **kw,
        }
    )


def flow_small(**kw) -> FlowConfig:
    return FlowConfig(
        **{
            **dict(
                dim=64,
                heads=4,
                depth=3,
                context_layers=1,
                mlp_ratio=2.0,
                encoder_width=48,
                grid=3,
                image_size=48,
                sample_steps=8,
            ),
            **kw,
        }
    )


def flow_base(**kw) -> FlowConfig:
    return FlowConfig(**kw)


PRESETS = {"smoke": flow_smoke, "small": flow_small, "base": flow_base}


def keyframe_visibility(model: TopoCapFlow, batch: dict, cfg: FlowConfig) -> torch.Tensor:
    """``(B, T)`` training visibility: a stride drawn per clip, then random frame dropout; with ``keyframe_dense``
    that share of the clips (drawn per clip) sees every real frame instead."""
    fm = batch["frame_mask"]
    strides = torch.tensor(cfg.keyframe_strides or [1], device=fm.device)
    pick = strides[torch.randint(len(strides), (fm.shape[0],), device=fm.device)]  # (B,)
    vis = model.visible_frames(batch, pick)
    if cfg.frame_dropout > 0:
        vis = vis & (torch.rand(vis.shape, device=fm.device) >= cfg.frame_dropout)
    if cfg.keyframe_dense > 0:
        dense = torch.rand(fm.shape[0], device=fm.device) < cfg.keyframe_dense  # (B,)
        vis = torch.where(dense[:, None], model.visible_frames(batch), vis)  # stride 1
    return vis


def keyframe_schedule(cfg: FlowConfig, done: float) -> FlowConfig:
    """The config a training step uses when ``done`` of the budget is used: within the first ``keyframe_warmup``
    every frame is visible (stride 1, no frame dropout); over the next ``keyframe_ramp`` the share of clips that
    see every frame (``keyframe_dense``) falls linearly from 1 to the value set; after that ``cfg`` as set."""
    if list(cfg.keyframe_strides or [1]) == [1] and cfg.frame_dropout <= 0:
        return cfg  # every frame is seen anyway
    if done < cfg.keyframe_warmup:
        return replace(cfg, keyframe_strides=[1], frame_dropout=0.0)
    left = 1.0 - (done - cfg.keyframe_warmup) / cfg.keyframe_ramp if cfg.keyframe_ramp > 0 else 0.0
    if left > 1e-9 and cfg.keyframe_dense < 1:  # within the ramp: 1 at the warm-up's end, 0 at the ramp's
        return replace(cfg, keyframe_dense=cfg.keyframe_dense + (1.0 - cfg.keyframe_dense) * left)
    return cfg


def flow_loss(net, batch: dict, cfg: FlowConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """Velocity MSE of one batch (``net`` may be the DDP wrapper)."""
    model: TopoCapFlow = getattr(net, "module", net)
    x1 = model.target_latent(batch)  # (B, T, L, d)
    x0 = torch.randn_like(x1)
    path = RectifiedFlowPath(cfg.logit_mean, cfg.logit_std)
    ps = path.sample(x0, x1, path.sample_t(x1.shape[0], x1.device))
    visible = keyframe_visibility(model, batch, cfg)
    extras: dict = {}
    cond = model.condition(batch, visible, extras)
    v = model.velocity(ps.x_t, ps.t, **cond)  # (B, T, L, d)
    m = batch["frame_mask"][:, :, None, None].to(v.dtype)
    err = ((v.float() - ps.velocity) ** 2) * m
    denom = (m.sum() * v.shape[2] * v.shape[3]).clamp_min(1.0)
    loss = err.sum() / denom
    parts = {"velocity_mse": float(loss.detach())}
    if cfg.w_aux > 0:
        z_hat = model.regress_from_context(cond).float()  # (B, T, L, d) standardised
        aux = (((z_hat - x1) ** 2) * m).sum() / denom
        parts["aux_mse"] = float(aux.detach())
        loss = loss + cfg.w_aux * aux
        if cfg.w_aux_pos > 0 or cfg.w_aux_pose > 0:
            pos, pose = decoded_errors(model, batch, z_hat * model.z_std + model.z_mean)
            parts["aux_pos"], parts["aux_pose"] = float(pos.detach()), float(pose.detach())
            loss = loss + cfg.w_aux_pos * pos + cfg.w_aux_pose * pose
    if cfg.w_keypoints > 0:
        from .locate import joint_location_error

        # the detector sees every frame with video, whatever the keyframe mask hides from the refiner
        detected = joint_location_error(
            extras["keypoints"][..., :2], batch, model.visible_frames(batch), in_frame=True
        )
        parts["keypoints"] = float(detected.detach())
        loss = loss + cfg.w_keypoints * detected
    return loss, parts


def decoded_position_error(model: TopoCapFlow, batch: dict, z: torch.Tensor) -> torch.Tensor:
    """Mean squared error of the global joint positions ``z (B, T, L, d)`` (CVAE scale) decodes to on the batch's
    rigs, against the batch's motion, in the CVAE's normalised frame (rest extent 1, the window's first root
    position removed) and the model's motion frame (:meth:`TopoCapFlow.in_heading_frame`); over real joints and
    frames. The CVAE is frozen: the gradient reaches ``z`` only."""
    return decoded_errors(model, batch, z)[0]


def decoded_errors(model: TopoCapFlow, batch: dict, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`decoded_position_error` and its pose part from one decode: the same squared error once each frame's
    joint centroid is removed from both skeletons (the travel part is the centroids' squared error; the two add up
    to the whole, as for :func:`topocap_model.metrics.pose_and_travel`)."""
    from ..cvae import root_shift
    from ..losses import _masked_mean, targets
    from ..metrics import joint_centroid

    rigs = model.in_heading_frame(batch)
    sk = model.cvae.skeleton_tokens(rigs)
    out = model.cvae.decode(z, rigs, rigs["frame_mask"], sk)
    out["root_shift"] = root_shift(rigs, sk)
    true = targets(rigs, out)["global_pos"]  # (B, T, J, 3)
    valid = rigs["frame_mask"][:, :, None] & rigs["joint_mask"][:, None, :]  # (B, T, J)
    diff = out["global_pos"].float() - true  # (B, T, J, 3)
    centroid = joint_centroid(diff, rigs["joint_mask"])  # (B, T, 1, 3) the centroids' difference
    whole = _masked_mean(diff.square().sum(-1), valid)  # the CVAE's "pos" term
    return whole, _masked_mean((diff - centroid).square().sum(-1), valid)


def _loader(data, tcfg, cfg: FlowConfig, split, seed):
    return make_video_loader(
        data,
        tcfg.batch_size,
        tcfg.window,
        cfg.image_size,
        split=split,
        seed=seed,
        balanced=tcfg.balanced,
        num_workers=tcfg.num_workers,
        whole_batches=True,
        use_features=cfg.cached_features,
        joints=needs_joints(cfg),
        frame_cache_mb=cfg.frame_cache_mb,
    )


def needs_joints(cfg: FlowConfig) -> bool:
    """Whether training reads the clips' joints as the videos' cameras see them (``joints_camera``, ``focal``): the
    true-joints diagnostic reads them, the keypoint encoder's loss is supervised by them."""
    return cfg.encoder == "joints" or cfg.w_keypoints > 0


@torch.no_grad()
def prepare(model: TopoCapFlow, cfg: FlowConfig, tcfg, data, split, device, batches: int = 8) -> None:
    """Load the frozen CVAE and measure the latent statistics (see the module docstring)."""
    from ..checkpoint import read
    from ..train import endless_batches, to_device

    if not cfg.cvae_checkpoint:
        raise ValueError("the flow model needs a trained CVAE: set model.cvae_checkpoint=RUN_FOLDER")
    _, weights = read(cfg.cvae_checkpoint)
    model.cvae.load_state_dict(weights)
    loader = _loader(data, tcfg, cfg, split, tcfg.seed + 12345)
    sums = torch.zeros(2, model.z_mean.numel(), dtype=torch.float64, device=device)
    n = 0.0
    stream = endless_batches(loader)  # an epoch is about one pass over the clips: may be fewer than `batches`
    for _ in range(batches):
        batch = to_device(next(stream), device)
        mu, _ = model.cvae.encode(model.in_heading_frame(batch))  # (B, T, L, d)
        m = batch["frame_mask"][:, :, None, None].to(mu.dtype)
        sums[0] += (mu * m).sum((0, 1, 2)).double()
        sums[1] += (mu**2 * m).sum((0, 1, 2)).double()
        n += float(m.sum()) * mu.shape[2]
    mean = sums[0] / max(n, 1.0)
    std = (sums[1] / max(n, 1.0) - mean**2).clamp_min(1e-8).sqrt().clamp_min(1e-3)
    model.z_mean.copy_(mean.float())
    model.z_std.copy_(std.float())
    log.info(
        "latent statistics over %d tokens: |mean| %.3f, std %.3f", int(n), float(mean.abs().mean()), float(std.mean())
    )


def add_eval_arguments(p) -> None:
    """``topocap eval flow``'s own options: keyframe strides and how z is sampled."""
    p.add_argument("--strides", type=int, nargs="+", default=[1, 4, 8], help="keyframe strides")
    p.add_argument("--sampler", choices=["euler", "heun"], help="ODE sampler (default: the config's)")
    p.add_argument("--sample-steps", type=int, help="sampler steps (default: the config's)")
    p.add_argument(
        "--temperature",
        type=float,
        nargs="+",
        metavar="T",
        help="sampling temperatures, rows for each (default: the config's, 1; 0: deterministic)",
    )
    p.add_argument("--seed", type=int, default=0, help="sampling seed")


def evaluate(model: TopoCapFlow, data, split, options: EvalOptions) -> list[dict]:
    """Rows of ``split`` per keyframe stride and temperature (:func:`topocap_model.evaluate.evaluate_flow`), the
    baselines' last unless ``options.baselines`` is false."""
    from ..baselines import BASELINES
    from ..evaluate import evaluate_flow

    x = {"strides": [1, 4, 8], "sampler": None, "sample_steps": None, "temperature": None, "seed": 0, **options.extra}
    rows = evaluate_flow(
        model,
        data,
        split,
        window=options.window,
        strides=tuple(x["strides"]),
        batch_size=options.batch_size,
        device=options.device,
        steps=x["sample_steps"],
        method=x["sampler"],
        seed=x["seed"],
        temperatures=tuple(x["temperature"] or [None]),
    )
    return [r for r in rows if options.baselines or r["model"] not in BASELINES]


SPEC = ModelSpec(
    "flow",
    FlowConfig,
    PRESETS,
    TopoCapFlow,
    flow_loss,
    _loader,
    prepare,
    "smoke",
    schedule=keyframe_schedule,
    evaluate=evaluate,
    add_eval_arguments=add_eval_arguments,
)

"""The CVAE's registry entry: the training step (:func:`topocap_model.losses.cvae_loss`), the data loader, the
compiled step and the evaluation (reconstruction, with the baselines)."""

from __future__ import annotations

from ..spec import EvalOptions, ModelSpec
from .model import PRESETS, CVAEConfig, GraphCVAE


def step(net, batch: dict, cfg: CVAEConfig):
    from ..losses import cvae_loss

    out = net(batch)
    return cvae_loss({k: (v.float() if hasattr(v, "float") else v) for k, v in out.items()}, batch, cfg)


def loader(data, tcfg, cfg: CVAEConfig, split, seed):
    from mobjaverse.augment import MotionAugment
    from mobjaverse.torch_data import make_loader

    return make_loader(
        data,
        tcfg.batch_size,
        window=tcfg.window,
        balanced=tcfg.balanced,
        num_workers=tcfg.num_workers,
        split=split,
        seed=seed,
        whole_batches=True,
        min_frames=2,
        augment=MotionAugment.from_config(cfg.augment),
    )


def compiled_step(cfg: CVAEConfig, run_dir):
    """The compiled forward + loss (:class:`topocap_model.compiled_step.CompiledCVAEStep`) when ``cfg.compile``."""
    if not cfg.compile:
        return None
    from ..compiled_step import CompiledCVAEStep

    return CompiledCVAEStep(cfg.compile_joint_bucket, run_dir)


def evaluate(model, data, split, options: EvalOptions) -> list[dict]:
    """Reconstruction rows of ``split``: the model's, then the baselines' (:func:`topocap_model.evaluate.evaluate`)."""
    from ..evaluate import evaluate as reconstruct

    rows = reconstruct(
        model,
        data,
        split,
        window=options.window,
        batch_size=options.batch_size,
        device=options.device,
        baselines=options.baselines,
        groups=options.groups,
        per_clip=options.per_clip,
    )
    return rows if isinstance(rows, list) else [rows]


SPEC = ModelSpec("cvae", CVAEConfig, PRESETS, GraphCVAE, step, loader, compiled_step=compiled_step, evaluate=evaluate)

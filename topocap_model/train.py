"""The training loop every registered model uses (``topocap train cvae|flow``).

AdamW with linear warm-up and cosine decay (:mod:`.training.optim`), gradient clipping, an EMA of the
weights, mixed precision (bf16, or fp16 with a grad scaler) only on CUDA, atomic checkpoints (``last.pt``
to resume, ``final.pt`` at the end) and the published weights ``model.safetensors`` + ``config.json``
(:mod:`.checkpoint`), resume from ``last.pt``, a tqdm bar and a CSV log (plus TensorBoard when installed).
When launched by ``torchrun`` (``WORLD_SIZE`` > 1) it trains data-parallel with DDP; every rank samples its
own stream (seed + rank) and rank 0 writes the logs and checkpoints.

What differs between models (building, the forward + loss step, the data loader, preparation before a
fresh start) comes from the model's :class:`~topocap_model.spec.ModelSpec`.

Data: clips with ``split == "train"``; when no clip has a split (the split stage has not run), all clips.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import asdict
from pathlib import Path

import torch
from tqdm import tqdm

from mobjaverse.shards import ShardReader
from mobjaverse_schemas import layout

from . import checkpoint as ckpt
from . import registry
from .config import TrainConfig
from .config import load_config as _load_config
from .training import distributed
from .training.optim import budget_fraction, build_optimizer, lr_at
from .training.runlog import CsvLog, tensorboard

log = logging.getLogger(__name__)

__all__ = ["TrainConfig", "load_config", "lr_at", "train", "train_split", "to_device"]


def load_config(path, model: str = "cvae", overrides: list[str] | None = None):
    """``(model config, TrainConfig)`` of registered model ``model`` from a YAML file and overrides."""
    spec = registry.get(model)
    return _load_config(path, spec.presets, spec.config_cls, overrides, spec.default_preset)


def train_split(data: str | os.PathLike) -> str | list | None:
    """The ``split`` values to train on: None (all clips) when no clip has a split, else ``"train"`` and
    clips whose split is null (not assigned)."""
    splits = ShardReader(data, "clips", columns=["split"]).read_column("split").to_pylist()
    if not splits:
        raise ValueError(f"{data}: no clips under {layout.clips_dir(data)}")
    if all(s is None for s in splits):
        log.warning("%s: no clip has a split; training on all %d clips", data, len(splits))
        return None
    if None in splits:
        return ["train", None]
    if "train" not in splits:
        raise ValueError(f"{data}: clips have splits but none is 'train'")
    return "train"


def to_device(batch: dict, device) -> dict:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}


def endless_batches(loader):
    """The loader's batches epoch after epoch, each epoch with new crops and draws (``set_epoch``).

    The models' training loaders have epochs of about one pass over the clips
    (:func:`mobjaverse.torch_data.epoch_draws`), because a window is drawn per ``(seed, epoch, clip)``.
    """
    epoch = 0
    while True:
        loader.dataset.set_epoch(epoch)
        if hasattr(loader.sampler, "set_epoch"):
            loader.sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def train(
    data: str | os.PathLike,
    mcfg,
    tcfg: TrainConfig,
    out: str | os.PathLike,
    resume: bool = False,
    device: str | None = None,
    progress: bool = True,
    model_name: str | None = None,
) -> Path:
    """Train the registered model whose config is ``mcfg`` and return the path of ``final.pt``."""
    name = model_name or registry.name_of(mcfg)
    spec = registry.get(name)
    rank, world = distributed.init()
    out = Path(out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    dev = distributed.device(device, world)
    torch.manual_seed(tcfg.seed + rank)
    model = spec.build(mcfg).to(dev)
    split = train_split(data)
    step, elapsed = 0, 0.0
    last = out / "last.pt"
    state = None
    if resume and last.is_file():
        state = ckpt.load(last, map_location=dev)
        if state["model_name"] != name:
            raise ValueError(f"{last}: a {state['model_name']} run, not {name}")
        model.load_state_dict(state["model"])
        step, elapsed = int(state["step"]), float(state.get("elapsed_s", 0.0))
        log.info("resumed %s at step %d", last, step)
    else:
        if resume:
            log.warning("--resume: %s does not exist; starting from scratch", last)
        if spec.prepare is not None:
            spec.prepare(model, mcfg, tcfg, data, split, dev)
    ema = ckpt.EMA(model, tcfg.ema) if tcfg.ema > 0 else None
    opt = build_optimizer(model, tcfg)
    if state is not None:
        if ema is not None and state.get("ema"):
            ema.model.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
    use_amp = dev.type == "cuda" and tcfg.amp in ("bf16", "fp16")
    amp_dtype = torch.bfloat16 if tcfg.amp == "bf16" else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and tcfg.amp == "fp16")
    net = distributed.wrap(model, dev, world)
    trainable = [p for p in model.parameters() if p.requires_grad]
    loader = spec.loader(data, tcfg, mcfg, split, tcfg.seed + rank + 1000 * step)
    step_fn = (spec.compiled_step(mcfg, out) if spec.compiled_step is not None else None) or spec.step

    def save_state(path: Path) -> None:
        if rank != 0:
            return
        ckpt.save(
            path,
            {
                "model_name": name,
                "model_config": asdict(mcfg),
                "train_config": asdict(tcfg),
                "model": model.state_dict(),
                "ema": ema.model.state_dict() if ema is not None else {},
                "optimizer": opt.state_dict(),
                "step": step,
                "elapsed_s": elapsed,
            },
        )

    writer = CsvLog(out / "log.csv", resume) if rank == 0 else None
    tb = tensorboard(out) if rank == 0 else None
    bar = tqdm(total=tcfg.steps, initial=step, disable=not progress or rank != 0, desc=f"train {name}", unit="step")
    model.train()
    batches = endless_batches(loader)
    t_log, n_log = time.perf_counter(), 0
    if tcfg.clock not in ("wall", "cpu"):
        raise ValueError(f"train.clock must be 'wall' or 'cpu', not {tcfg.clock!r}")
    clock = time.process_time if tcfg.clock == "cpu" else time.perf_counter
    on_plan = True  # whether the step runs on the model config as set (a schedule may change it early on)
    while step < tcfg.steps:
        if tcfg.max_minutes is not None and elapsed >= 60 * tcfg.max_minutes:
            log.info("time budget of %.2f min reached at step %d", tcfg.max_minutes, step)
            break
        t0 = clock()
        lr = tcfg.lr * lr_at(step, tcfg, elapsed)
        for g in opt.param_groups:
            g["lr"] = lr
        batch = to_device(next(batches), dev)
        step_cfg = mcfg
        if spec.schedule is not None:
            done = budget_fraction(step, tcfg, elapsed)
            step_cfg = spec.schedule(mcfg, done)
            if (step_cfg is mcfg) != on_plan:
                on_plan = step_cfg is mcfg
                log.info(
                    "step %d (%.0f%% of the budget): training on %s",
                    step,
                    100 * done,
                    "the model config as set" if on_plan else "the schedule's early model config",
                )
        with torch.autocast(dev.type, dtype=amp_dtype, enabled=use_amp):
            loss, parts = step_fn(net, batch, step_cfg)
        loss = loss.float()
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss at step {step}: {parts}")
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(opt)
        gnorm = torch.nn.utils.clip_grad_norm_(trainable, tcfg.grad_clip, foreach=True)
        scaler.step(opt)
        scaler.update()
        if ema is not None:
            ema.update(model)
        step += 1
        elapsed += clock() - t0
        n_log += len(batch["clip_id"])
        bar.update(1)
        if writer is not None and (step % tcfg.log_every == 0 or step == tcfg.steps):
            sps = n_log / max(1e-9, time.perf_counter() - t_log)
            row = {
                "step": step,
                "lr": lr,
                "loss": float(loss.detach()),
                "grad_norm": float(gnorm),
                "samples_per_s": sps,
                "elapsed_s": elapsed,
                **parts,
            }
            writer.write(row)
            if tb is not None:
                for k, v in row.items():
                    tb.add_scalar(f"train/{k}", v, step)
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
            t_log, n_log = time.perf_counter(), 0
        if step % tcfg.ckpt_every == 0:
            save_state(last)
    bar.close()
    save_state(last)
    final = out / "final.pt"
    save_state(final)
    if rank == 0:
        weights = ema.model.state_dict() if ema is not None else model.state_dict()
        ckpt.export(out, name, mcfg, tcfg, weights, step, "ema" if ema is not None else "raw")
    if writer is not None:
        writer.close()
    if tb is not None:
        tb.close()
    distributed.finish(world)
    return final

"""Training loop of the Graph CVAE on a curated shard folder (``topocap train cvae``).

AdamW with linear warm-up and cosine decay, gradient clipping, an EMA of the weights, mixed precision
(bf16, or fp16 with a grad scaler) only on CUDA, atomic checkpoints with the configs (``last.pt``, and
``final.pt`` at the end), resume from ``last.pt``, a tqdm bar and a CSV log (plus TensorBoard when
installed). When launched by ``torchrun`` (``WORLD_SIZE`` > 1) it trains data-parallel with DDP; every
rank samples its own stream (seed + rank) and rank 0 writes the logs and checkpoints.

Data: clips with ``split == "train"``; when no clip has a split (the split stage has not run), all clips.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from mobjaverse.shards import ShardReader

from . import checkpoint as ckpt
from .cvae import PRESETS, CVAEConfig, GraphCVAE
from .losses import cvae_loss

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    steps: int = 2000
    batch_size: int = 16
    window: int = 32  # frames per training item
    lr: float = 3e-4
    min_lr_ratio: float = 0.05  # cosine decays to lr * min_lr_ratio
    warmup: int = 100  # linear warm-up steps
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    ema: float = 0.995  # EMA decay per step (0 disables)
    amp: str = "bf16"  # bf16, fp16 or none; used only on CUDA
    balanced: bool = True  # sample every topology equally
    num_workers: int = 0
    log_every: int = 10
    ckpt_every: int = 200
    max_minutes: float | None = None  # stop (and checkpoint) after this much training time
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes carried into the checkpoint


def _build(cls, d: dict[str, Any], where: str):
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected some of {sorted(names)}")
    return cls(**d)


def load_config(path: str | os.PathLike) -> tuple[CVAEConfig, TrainConfig]:
    """Read a YAML config with ``model:`` (``preset:`` plus CVAEConfig overrides) and ``train:`` sections."""
    try:
        import yaml
    except ImportError as e:  # pragma: no cover - pyyaml ships with the pipeline extra
        raise ImportError("reading configs needs pyyaml: pip install 'mobjaverse[pipeline]'") from e
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such config")
    doc = yaml.safe_load(path.read_text()) or {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a config is a mapping with model: and train: sections")
    model = dict(doc.get("model") or {})
    preset = model.pop("preset", "smoke")
    if preset not in PRESETS:
        raise ValueError(f"{path}: unknown model preset {preset!r}; choose from {sorted(PRESETS)}")
    base = asdict(PRESETS[preset]())
    names = set(base)
    unknown = sorted(set(model) - names)
    if unknown:
        raise ValueError(f"{path}: unknown model keys {unknown}")
    mcfg = CVAEConfig(**{**base, **model})
    tcfg = _build(TrainConfig, dict(doc.get("train") or {}), f"{path} train")
    return mcfg, tcfg


def lr_at(step: int, cfg: TrainConfig, elapsed_s: float = 0.0) -> float:
    """Warm-up then cosine, as a multiple of ``cfg.lr``.

    The cosine's progress is the larger of the step fraction and, under a time budget (``max_minutes``),
    the fraction of the budget used, so a budgeted run still anneals to ``min_lr_ratio``.
    """
    if step < cfg.warmup:
        return (step + 1) / max(1, cfg.warmup)
    prog = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    if cfg.max_minutes:
        prog = max(prog, elapsed_s / (60.0 * cfg.max_minutes))
    prog = min(1.0, prog)
    return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * prog))


def train_split(data: str | os.PathLike) -> str | list | None:
    """The ``split`` values to train on: None (all clips) when no clip has a split, else ``"train"`` and
    clips whose split is null (not assigned)."""
    splits = ShardReader(data, "clips", columns=["split"]).read_column("split").to_pylist()
    if not splits:
        raise ValueError(f"{data}: no clips under {Path(data) / 'clips'}")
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


def _batches(loader):
    epoch = 0
    while True:
        loader.dataset.set_epoch(epoch)
        if hasattr(loader.sampler, "set_epoch"):
            loader.sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def _dist():
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), world


def train(data: str | os.PathLike, mcfg: CVAEConfig, tcfg: TrainConfig, out: str | os.PathLike,
          resume: bool = False, device: str | None = None, progress: bool = True) -> Path:  # fmt: skip
    """Train and return the path of the final checkpoint."""
    from mobjaverse.torch_data import make_loader

    rank, world = _dist()
    out = Path(out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    if world > 1 and torch.cuda.is_available():
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", rank)))
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    torch.manual_seed(tcfg.seed + rank)
    model = GraphCVAE(mcfg).to(dev)
    ema = ckpt.EMA(model, tcfg.ema) if tcfg.ema > 0 else None
    decay, no_decay = [], []
    for n, p in model.named_parameters():
        (no_decay if p.ndim < 2 or "norm" in n else decay).append(p)
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": tcfg.weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}], lr=tcfg.lr, betas=(0.9, 0.99),
                            fused=True)  # fmt: skip  # one kernel for all parameters, not a loop of small ops
    use_amp = dev.type == "cuda" and tcfg.amp in ("bf16", "fp16")
    amp_dtype = torch.bfloat16 if tcfg.amp == "bf16" else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and tcfg.amp == "fp16")
    step, elapsed = 0, 0.0
    last = out / "last.pt"
    if resume and last.is_file():
        state = ckpt.load(last, map_location=dev)
        model.load_state_dict(state["model"])
        if ema is not None and state.get("ema"):
            ema.model.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        step, elapsed = int(state["step"]), float(state.get("elapsed_s", 0.0))
        log.info("resumed %s at step %d", last, step)
    elif resume:
        log.warning("--resume: %s does not exist; starting from scratch", last)
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)
    loader = make_loader(data, tcfg.batch_size, window=tcfg.window, balanced=tcfg.balanced,
                         num_workers=tcfg.num_workers, split=train_split(data), seed=tcfg.seed + rank + 1000 * step,
                         num_samples=max(tcfg.batch_size, 1) * 1000, min_frames=2)  # fmt: skip

    def save_state(path: Path) -> None:
        if rank != 0:
            return
        ckpt.save(path, {"model_config": asdict(mcfg), "train_config": asdict(tcfg), "model": model.state_dict(),
                         "ema": ema.model.state_dict() if ema is not None else {}, "optimizer": opt.state_dict(),
                         "step": step, "elapsed_s": elapsed})  # fmt: skip

    writer = _CsvLog(out / "log.csv", resume) if rank == 0 else None
    tb = _tensorboard(out) if rank == 0 else None
    bar = tqdm(total=tcfg.steps, initial=step, disable=not progress or rank != 0, desc="train cvae", unit="step")
    model.train()
    batches = _batches(loader)
    t_log, n_log = time.perf_counter(), 0
    while step < tcfg.steps:
        if tcfg.max_minutes is not None and elapsed >= 60 * tcfg.max_minutes:
            log.info("time budget of %.2f min reached at step %d", tcfg.max_minutes, step)
            break
        t0 = time.perf_counter()
        lr = tcfg.lr * lr_at(step, tcfg, elapsed)
        for g in opt.param_groups:
            g["lr"] = lr
        batch = to_device(next(batches), dev)
        with torch.autocast(dev.type, dtype=amp_dtype, enabled=use_amp):
            output = net(batch)
        loss, parts = cvae_loss({k: (v.float() if torch.is_tensor(v) else v) for k, v in output.items()}, batch, mcfg)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss at step {step}: {parts}")
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(opt)
        gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip, foreach=True)
        scaler.step(opt)
        scaler.update()
        if ema is not None:
            ema.update(model)
        step += 1
        elapsed += time.perf_counter() - t0
        n_log += len(batch["clip_id"])
        bar.update(1)
        if writer is not None and (step % tcfg.log_every == 0 or step == tcfg.steps):
            sps = n_log / max(1e-9, time.perf_counter() - t_log)
            row = {"step": step, "lr": lr, "loss": float(loss.detach()), "grad_norm": float(gnorm),
                   "samples_per_s": sps, "elapsed_s": elapsed, **parts}  # fmt: skip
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
    if writer is not None:
        writer.close()
    if tb is not None:
        tb.close()
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
    return final


class _CsvLog:
    """Append rows to a CSV file; the header is the first row's keys."""

    def __init__(self, path: Path, resume: bool):
        self.path = path
        self._fields: list[str] | None = None
        self._fh = open(path, "a" if resume and path.is_file() else "w", newline="")  # noqa: SIM115
        if resume and path.is_file() and path.stat().st_size:
            with open(path) as f:
                self._fields = next(csv.reader(f), None)
        self._w = None

    def write(self, row: dict) -> None:
        if self._fields is None:
            self._fields = list(row)
        if self._w is None:
            self._w = csv.DictWriter(self._fh, fieldnames=self._fields, extrasaction="ignore")
            if self._fh.tell() == 0:
                self._w.writeheader()
        self._w.writerow(row)
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def _tensorboard(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(out / "tb"))

"""Data-parallel training under ``torchrun``: process group, device, wrapping and teardown."""

from __future__ import annotations

import os

import torch


def init() -> tuple[int, int]:
    """``(rank, world_size)``; starts the process group when ``WORLD_SIZE`` > 1 (NCCL on CUDA, else gloo)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if torch.cuda.is_available():
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", dist.get_rank())))
    return dist.get_rank(), world


def device(name: str | None, world: int) -> torch.device:
    """The training device: ``name``, else this rank's GPU, else the CPU."""
    if name:
        return torch.device(name)
    if torch.cuda.is_available():
        return torch.device("cuda", torch.cuda.current_device()) if world > 1 else torch.device("cuda")
    return torch.device("cpu")


def wrap(model: torch.nn.Module, dev: torch.device, world: int) -> torch.nn.Module:
    """``model`` in DDP when more than one process trains (unused frozen parts are allowed)."""
    if world <= 1:
        return model
    ids = [dev.index] if dev.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


def finish(world: int) -> None:
    if world <= 1:
        return
    import torch.distributed as dist

    dist.barrier()
    dist.destroy_process_group()

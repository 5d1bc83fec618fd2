"""The CVAE's training step (forward + loss) under ``torch.compile`` with static shapes (``model.compile: true``).

At CPU training sizes the eager step costs per op, not per element (a few thousand aten calls of about a
thousand elements each), so fusing ops is what makes it faster. ``torch.compile(dynamic=False)`` compiles one
graph per input shape; the window fixes ``T`` and the batch size ``B``, and :func:`pad_joints` pads the joint
count ``J`` (the batch's largest skeleton) up to a multiple of ``joint_bucket``, so a run compiles once per
bucket that its batches reach. Padded joints are what the loader's padding already is (identity rotations,
zero offsets, parent -1, masked out, seeing only themselves), so the loss and its gradients are those of the
unpadded batch (``tests/topocap_model/test_compiled_step.py``).

Nothing in the compiled graph depends on the data: the structural descriptors come from the ancestor matrix
(:func:`topocap_model.structure.structural_features`), pointer doubling runs ``ceil(log2 J)`` rounds
(:func:`topocap_model.kinematics.ancestor_plan`), attention masks keep their empty-row zeroing, the
reparameterisation noise is drawn outside (eager RNG, so a seed gives the same noise with or without
compilation) and the loss parts come back as tensors.

The inductor cache goes to ``$TORCHINDUCTOR_CACHE_DIR`` when set, else to ``compile_cache/`` of the run folder,
so a resumed run does not compile again.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import torch

log = logging.getLogger(__name__)

#: Per-joint batch keys and the value their padding takes (the loader's padding, mobjaverse.torch_data).
_JOINT_AXIS = {
    "rotations": 2,
    "offsets": 2,
    "rest_rotations": 1,
    "rest_positions": 1,
    "parents": 1,
    "joint_mask": 1,
    "depth": 1,
    "joint_skin_weight": 1,
}


def bucket_size(j: int, bucket: int) -> int:
    """``j`` rounded up to a multiple of ``bucket`` (``bucket <= 1``: ``j``)."""
    return j if bucket <= 1 else -(-j // bucket) * bucket


def pad_joints(batch: dict, size: int) -> dict:
    """The batch with its joint axis padded to ``size`` joints (a shallow copy; unchanged when already that size)."""
    j = batch["parents"].shape[1]
    if size < j:
        raise ValueError(f"cannot pad {j} joints down to {size}")
    if size == j:
        return batch
    out = dict(batch)
    extra = size - j
    for key, axis in _JOINT_AXIS.items():
        x = batch.get(key)
        if x is None:
            continue
        shape = list(x.shape)
        shape[axis] = extra
        fill = x.new_zeros(shape)
        if key in ("rotations", "rest_rotations"):
            fill[..., 0] = 1.0  # identity quaternion (w, x, y, z)
        elif key == "parents":
            fill -= 1
        out[key] = torch.cat([x, fill], axis)
    nb = batch["neighbour_mask"]
    grown = nb.new_zeros(nb.shape[0], size, size)
    grown[:, :j, :j] = nb
    idx = torch.arange(j, size, device=nb.device)
    grown[:, idx, idx] = True  # a padded joint sees only itself
    out["neighbour_mask"] = grown
    return out


def _cache_dir(run_dir: str | os.PathLike | None) -> None:
    if os.environ.get("TORCHINDUCTOR_CACHE_DIR") or run_dir is None:
        return
    path = Path(run_dir) / "compile_cache"
    path.mkdir(parents=True, exist_ok=True)
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(path)


def _forward_loss(net, batch: dict, noise: torch.Tensor, keep: torch.Tensor | None, cfg):
    from .losses import cvae_loss_terms

    out = net(batch, noise=noise, keep_reference=keep)
    out = {k: (v.float() if torch.is_tensor(v) else v) for k, v in out.items()}
    return cvae_loss_terms(out, batch, cfg)


_COMPILED: dict[str, object] = {}


class CompiledCVAEStep:
    """A drop-in for the registry's CVAE ``step(net, batch, cfg)``: joints padded to a bucket, forward + loss
    compiled with static shapes; returns ``(loss, parts as floats)`` like the eager step."""

    def __init__(self, joint_bucket: int = 8, run_dir: str | os.PathLike | None = None, backend: str = "inductor"):
        _cache_dir(run_dir)
        self.joint_bucket = joint_bucket
        self.shapes: dict[tuple, float] = {}  # input shape -> seconds its first (compiling) call took
        if backend not in _COMPILED:  # one compiled function per process: a second run reuses its graphs
            _COMPILED[backend] = torch.compile(_forward_loss, dynamic=False, backend=backend)
        self._fn = _COMPILED[backend]

    def __call__(self, net, batch: dict, cfg):
        model = getattr(net, "module", net)
        size = bucket_size(batch["parents"].shape[1], self.joint_bucket)
        padded = pad_joints({k: v for k, v in batch.items() if torch.is_tensor(v)}, size)
        b, t = padded["frame_mask"].shape
        noise = torch.randn(b, t, model.cfg.num_latents, model.cfg.latent_dim, device=padded["rotations"].device)
        # the reference dropout's draw also stays outside the graph (the eager RNG)
        keep = model.reference_keep(b, noise.device) if model.cfg.reference_dropout > 0 and net.training else None
        key = (b, t, size)
        first = key not in self.shapes
        t0 = time.perf_counter()
        loss, parts = self._fn(net, padded, noise, keep, cfg)
        if first:
            self.shapes[key] = time.perf_counter() - t0
            log.info(
                "first step of batch %d x %d frames x %d joints: %.1f s (compiling unless this process has the graph)",
                b,
                t,
                size,
                self.shapes[key],
            )
        return loss, {k: float(v.detach()) for k, v in parts.items()}

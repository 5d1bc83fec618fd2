"""Evaluation per split (``topocap eval cvae|flow``): MPJPE, MPJVE, CD, GD, pose MPJPE and travel (see metrics.py),
with baselines.

Each clip of a split contributes its first ``window`` frames (``window=None``: the whole clip). Values are
averaged over clips.

* CVAE: reconstruction, z = the encoder's mean (no sampling), decoded on the clip's own skeleton.
* Flow: z sampled from the clip's video (seeded, so repeatable) at each keyframe stride (visual evidence
  every X frames; the paper's Table 4 uses 1, 4 and 8), decoded on the clip's skeleton by the frozen CVAE.
* Baselines, in the same table and on the same windows: the rest pose held (``rest pose``) and the
  first frame held (``first frame held``). Both, like the models, are placed at the clip's true
  first-frame root position (monocular video cannot recover the absolute place in the scene), so a
  model's row can be read against them (:mod:`topocap_model.baselines`). :data:`BASELINES` is the table
  of baseline predictors; swap or extend it to compare against others.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import partial
from typing import Any

import torch
from torch.utils.data import DataLoader

from mobjaverse.shards import ShardReader

from . import baselines
from . import metrics as M
from .cvae import root_shift
from .train import to_device

SPLITS = ("val_seen", "val_unseen")
STRIDES = (1, 4, 8)
_LABELS = {
    "mpjpe": "MPJPE (mm)",
    "mpjve": "MPJVE (mm/frame)",
    "cd": "CD (extent)",
    "gd": "GD (rad)",
    "pose": "pose MPJPE (mm)",
    "travel": "travel (mm)",
}
#: (table header, metric key) of every metric, in :data:`topocap_model.metrics.METRICS` order.
COLUMNS = tuple((_LABELS[k], k) for k in M.METRICS)
#: The columns given in millimetres (two decimals in a table; the others four).
MM_COLUMNS = ("mpjpe", "mpjve", "pose", "travel")


def prediction_metrics(local_rot: torch.Tensor, offsets_m: torch.Tensor, batch: dict) -> dict[str, torch.Tensor]:
    """Per-sample metrics ``(B,)`` of predicted locals ``(B, T, J, 4)``, ``(B, T, J, 3)`` (metres) on the batch's
    own skeletons (:func:`topocap_model.metrics.reconstruction_metrics`)."""
    return M.reconstruction_metrics(batch, local_rot, offsets_m)


def batch_metrics(model, batch: dict) -> dict[str, torch.Tensor]:
    """Per-sample metrics ``(B,)`` of the CVAE reconstructing ``batch`` on its own skeletons."""
    out = model(batch, sample=False)
    return prediction_metrics(out["local_rot"], out["offsets_m"], batch)


#: Baseline predictors, name -> ``batch -> (local rotations, offsets in metres)`` (:mod:`.baselines`).
BASELINES: dict[str, Callable[[dict], tuple[torch.Tensor, torch.Tensor]]] = {
    name: partial(baselines.predict, name) for name in baselines.BASELINES
}


def _loader(data, split, window, batch_size, max_clips, video: bool, image_size: int = 64, joints: bool = False):
    from mobjaverse.torch_data import ClipWindowDataset, collate

    if video:
        from .flow.data import VideoWindowDataset, collate_video

        ds = VideoWindowDataset(
            data, image_size=image_size, window=window, split=split, random_crop=False, min_frames=2, joints=joints
        )
        fn = collate_video
    else:
        ds = ClipWindowDataset(data, window=window, split=split, random_crop=False, min_frames=2)
        fn = collate
    if max_clips is not None:
        ds.indices = ds.indices[:max_clips]
    return DataLoader(ds, batch_size=batch_size, shuffle=False, collate_fn=fn)


class _Mean:
    def __init__(self):
        self.sums = {k: 0.0 for _, k in COLUMNS}
        self.n = 0

    def add(self, vals: dict[str, torch.Tensor]) -> None:
        for k in self.sums:
            self.sums[k] += float(vals[k].sum())
        self.n += len(next(iter(vals.values())))

    def row(self, **labels) -> dict[str, Any]:
        n = self.n
        return {**labels, "clips": n, **{k: (v / n if n else float("nan")) for k, v in self.sums.items()}}


#: The clip groups of :func:`clip_group`, in table order.
GROUPS = ("humans", "animals", "robots/props", "generated")
_ANIMALS = ("quadruped", "hexapod", "octopod", "bird", "fish", "serpentine", "insect", "animal")
#: Clip-table columns the per-clip rows and groups are read from.
_CLIP_COLUMNS = ("clip_id", "asset_id", "rig_hash", "source_format", "category")


def clip_group(meta: dict[str, Any]) -> str:
    """The evaluation group of a clip from its clip-table row (``source_format``, ``category``): ``generated``
    (the project's own generator), ``humans`` (human motion capture: a BVH of a biped), ``animals`` (a real rig
    of a legged or limbless animal category) or ``robots/props`` (every other real rig: figures, machines,
    articulated objects)."""
    fmt, cat = meta.get("source_format"), (meta.get("category") or "").lower()
    if fmt == "synthetic":
        return "generated"
    if fmt == "bvh" and cat in ("biped", "human", "humanoid"):
        return "humans"
    if cat in _ANIMALS:
        return "animals"
    return "robots/props"


def _clip_table(data) -> dict[str, dict[str, Any]]:
    """clip id -> its :data:`_CLIP_COLUMNS` (those the table has)."""
    reader = ShardReader(data, "clips", columns=list(_CLIP_COLUMNS))
    cols = {c: reader.read_column(c).to_pylist() for c in _CLIP_COLUMNS}
    return {cid: {c: v[i] for c, v in cols.items()} for i, cid in enumerate(cols["clip_id"])}


@torch.no_grad()
def evaluate(
    model,
    data: str | os.PathLike,
    split: str | None,
    window: int | None = 64,
    batch_size: int = 16,
    device: str | torch.device = "cpu",
    max_clips: int | None = None,
    baselines: bool = False,
    groups: bool = False,
    per_clip: bool = False,
) -> dict[str, Any] | list[dict[str, Any]]:
    """CVAE reconstruction: mean metrics over the clips of ``split`` (None: every clip; ``clips``: their number,
    0 when empty).

    With ``baselines`` a list of rows: the model's, then one per entry of :data:`BASELINES`. ``groups`` adds
    the same rows per clip group (:func:`clip_group`; a ``group`` key, groups in :data:`GROUPS` order), and
    ``per_clip`` one row per clip and predictor (``clip_id``, ``asset_id``, ``rig_hash``, ``group``), after
    the mean rows; either makes the result a list.
    """
    model.eval()
    names = ["cvae", *(BASELINES if baselines else ())]
    acc = {(n, None): _Mean() for n in names}
    clips: list[dict[str, Any]] = []
    table = _clip_table(data) if groups or per_clip else {}
    for batch in _loader(data, split, window, batch_size, max_clips, video=False):
        batch = to_device(batch, device)
        vals = {"cvae": batch_metrics(model, batch)}
        for name, fn in BASELINES.items() if baselines else ():
            vals[name] = prediction_metrics(*fn(batch), batch)
        meta = [table.get(c, {}) for c in batch["clip_id"]] if table else []
        for name, v in vals.items():
            acc[name, None].add(v)
            if groups:
                for i, m in enumerate(meta):
                    acc.setdefault((name, clip_group(m)), _Mean()).add({k: x[i : i + 1] for k, x in v.items()})
            if per_clip:
                for i, cid in enumerate(batch["clip_id"]):
                    m = meta[i]
                    clips.append(
                        {
                            "split": split or "all",
                            "model": name,
                            "clip_id": cid,
                            "asset_id": m.get("asset_id"),
                            "rig_hash": m.get("rig_hash"),
                            "group": clip_group(m),
                            "frames": int(batch["frame_mask"][i].sum()),
                            **{k: float(v[k][i]) for _, k in COLUMNS},
                        }
                    )
    sp = split or "all"
    rows = [acc[n, None].row(split=sp, model=n) for n in names]
    if groups:
        rows += [acc[n, g].row(split=sp, group=g, model=n) for g in GROUPS for n in names if (n, g) in acc]
    if not (baselines or groups or per_clip):
        return rows[0]
    return rows + clips


@torch.no_grad()
def evaluate_flow(
    model,
    data: str | os.PathLike,
    split: str | None,
    window: int | None = 64,
    strides: tuple[int, ...] = STRIDES,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    steps: int | None = None,
    method: str | None = None,
    seed: int = 0,
    max_clips: int | None = None,
    temperatures: tuple[float | None, ...] = (None,),
) -> list[dict[str, Any]]:
    """Flow rows (one per stride and sampling temperature) and baseline rows for the clips of ``split`` that have
    a video. A temperature of None is the model config's; rows at a temperature other than 1 are labelled
    ``flow T=<t>`` (``T=0``: the deterministic sample from the noise's mean).

    A model trained with an auxiliary regression head (``w_aux > 0``) also gets ``regress`` rows: the z its
    head reads from the video, decoded the same way, with no sampling.
    """
    model.eval()
    temps = list(dict.fromkeys(model.cfg.temperature if t is None else float(t) for t in temperatures))
    labels = {t: "flow" if t == 1.0 else f"flow T={t:g}" for t in temps}
    acc = {(t, s): _Mean() for t in temps for s in strides}
    reg = {s: _Mean() for s in strides} if getattr(model, "aux_head", None) is not None else {}
    base = {k: _Mean() for k in BASELINES}
    loader = _loader(
        data,
        split,
        window,
        batch_size,
        max_clips,
        video=True,
        image_size=model.cfg.image_size,
        joints=model.encoder.reads == "joints",
    )
    for k, batch in enumerate(loader):
        batch = to_device(batch, device)
        sk = model.cvae.skeleton_tokens(batch)
        shift = root_shift(batch, sk)  # (B, 3) the true first-frame root placement, as for the baselines
        for s in strides:
            cond = model.conditioning(batch, s)  # the video read once per stride, for every temperature and the head
            for tau in temps:
                z = model.sample(batch, steps=steps, method=method, seed=seed + 1000 * k, temperature=tau, cond=cond)
                out = model.decode(z, batch, shift)
                acc[tau, s].add(prediction_metrics(out["local_rot"], out["offsets_m"], batch))
            if reg:
                out = model.decode(model.regress(batch, cond=cond), batch, shift)
                reg[s].add(prediction_metrics(out["local_rot"], out["offsets_m"], batch))
        for name, fn in BASELINES.items():
            base[name].add(prediction_metrics(*fn(batch), batch))
    sp = split or "all"
    return [
        *(acc[t, s].row(split=sp, model=labels[t], stride=s) for t in temps for s in strides),
        *(reg[s].row(split=sp, model="regress", stride=s) for s in reg),
        *(base[n].row(split=sp, model=n, stride="-") for n in BASELINES),
    ]


def available_splits(data: str | os.PathLike) -> list[str | None]:
    """The evaluation splits present in the clip table (None: the table has no splits at all)."""
    splits = set(ShardReader(data, "clips", columns=["split"]).read_column("split").to_pylist())
    present = [s for s in SPLITS if s in splits]
    if present:
        return present
    return [None] if splits == {None} else []


def format_table(rows: list[dict[str, Any]], label: str = "split") -> str:
    """A Markdown table of evaluation rows (units in the headers); ``model``/``stride`` columns when present
    (a row without ``model`` is the evaluated checkpoint)."""
    extra = [c for c in ("group", "model", "stride") if any(c in r for r in rows)]
    head = f"| {label} | " + "".join(f"{c} | " for c in extra) + "clips | " + " | ".join(h for h, _ in COLUMNS) + " |"
    sep = "|" + "---|" * (len(COLUMNS) + 2 + len(extra))
    body = []
    for r in rows:
        vals = " | ".join(f"{r[k]:.2f}" if k in MM_COLUMNS else f"{r[k]:.4f}" for _, k in COLUMNS)
        cells = "".join(f"{r.get(c, {'model': 'checkpoint', 'group': 'all'}.get(c, ''))} | " for c in extra)
        body.append(f"| {r.get(label, r['split'])} | {cells}{r['clips']} | {vals} |")
    return "\n".join([head, sep, *body])

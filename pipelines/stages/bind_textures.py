"""Texture binding (the paper's Sec. 3.1, stage 5): give assets with a missing or poor texture a new one.

The binding runs once, in the driver, as the stage's plan (a :class:`~mobjaverse_pipelines.base.DatasetStage`): each
asset that a clip of the stage's input uses and that has a mesh is judged by
:func:`mobjaverse_pipelines.textures.quality.texture_problem`; when the problem is one of ``bind`` (default: every
problem) a :class:`~mobjaverse_pipelines.textures.binders.TextureBinder` makes a texture and UVs for it (``binder:
procedural`` offline by default, or ``http`` for a service; the views it gets are renders of the asset's
first clip). The asset table is written anew in the stage folder (``assets/``, every asset of the ingest,
the bound ones replaced), never changed in place; a bound asset's ``meta["texture_binding"]`` records the
binder, model, time and the problem it fixed, and ``meta["uv_origin"]`` the UV convention. Each binding is
kept in ``_bindings/`` as it is made, so a killed run does not ask a service twice. The render stage and
``mobjaverse render --assets`` use this table.

Clips pass through; a clip whose asset got a texture gets ``meta["texture_binding"]`` and a decision row
``texture_bound`` (the problem as the message); one whose binding failed gets ``meta["texture_binding_failed"]``
and a ``bind_failed`` row.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mobjaverse.data import Asset, Mesh, TextureRef
from mobjaverse_schemas import layout

from ..base import DatasetStage

log = logging.getLogger(__name__)

PROBLEMS = ("no_texture", "no_uvs", "texture_unreadable", "texture_small", "texture_flat")


def _safe(asset_id: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in asset_id)


@dataclass
class BindTextures(DatasetStage):
    """Options (YAML):

    Attributes:
        binder: ``procedural`` (default) or ``http``; ``binder_options`` its options (for ``http``:
            ``endpoint``, ``model``, ``api_key_env``, ``timeout_s``, ``max_retries``).
        bind: which problems to fix (default all of ``no_texture``, ``no_uvs``, ``texture_unreadable``,
            ``texture_small``, ``texture_flat``).
        min_side, flat_std: what counts as a small or a flat texture.
        views, size: the renders handed to the binder.
    """

    name = "bind_textures"
    writes_assets = True  # the runner publishes this stage's asset table as the curated folder's
    binder: str = "procedural"
    binder_options: dict[str, Any] = field(default_factory=dict)
    bind: list[str] = field(default_factory=lambda: list(PROBLEMS))
    min_side: int = 64
    flat_std: float = 2.0
    views: int = 4
    size: int = 256

    def needs(self) -> dict[str, str]:
        return {"PIL": "render"}  # reading and writing the textures

    def plan(self, view) -> dict:
        return self.bind_assets(view.context)

    def prepare(self, plan: dict[str, Any]) -> None:
        self._bound = plan.get("assets", {})

    def apply(self, clip):
        b = self._bound.get(clip.asset_id)
        if b is None:
            return clip
        if b["reason"] == "texture_bound":
            return clip.replace(meta_update={"texture_binding": b["binding"]}), "texture_bound", b["problem"]
        return clip.replace(meta_update={"texture_binding_failed": b["message"]}), "bind_failed", b["message"]

    def bind_assets(self, context) -> dict:
        from mobjaverse import records
        from mobjaverse.shards import ShardReader, ShardWriter

        from ..textures.binders import make_binder
        from ..textures.quality import texture_problem

        unknown = sorted(set(self.bind) - set(PROBLEMS))
        if unknown:
            raise ValueError(f"{self.name}: unknown problems {unknown}; known: {PROBLEMS}")
        binder = make_binder(self.binder, self.binder_options)
        sd = context.stage_dir
        cache = sd / "_bindings"
        cache.mkdir(parents=True, exist_ok=True)
        clips = ShardReader(context.input_dir, "clips", columns=["clip_id", "asset_id"])
        first_clip: dict[str, str] = {}
        for row in clips:
            first_clip.setdefault(row["asset_id"], row["clip_id"])
        src = context.source_dir
        tmp = sd / ".assets.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        problems: dict[str, int] = {}
        outcome: dict[str, dict[str, Any]] = {}
        bound = 0
        with ShardWriter(tmp, "assets", prefix="part") as out:
            for row in ShardReader(src, "assets") if layout.table_dir(src, layout.ASSETS).is_dir() else []:
                asset = records.row_to_asset(row)
                if asset.asset_id in first_clip:
                    problem = texture_problem(asset, self.min_side, self.flat_std)
                    if problem is not None:
                        problems[problem] = problems.get(problem, 0) + 1
                    if problem in self.bind:
                        try:
                            cid = first_clip[asset.asset_id]
                            asset = self._bind(asset, problem, binder, cache, context.input_dir, cid)
                            bound += 1
                            # the clips carry what was bound, not when: clip tables stay identical across runs
                            tb = asset.meta["texture_binding"]
                            outcome[asset.asset_id] = {
                                "reason": "texture_bound",
                                "problem": problem,
                                "binding": {k: tb[k] for k in ("binder", "model", "problem")},
                            }
                        except Exception as e:  # one asset's failure keeps its old texture, never the batch
                            log.warning("bind_textures: %s failed: %s", asset.asset_id, e)
                            outcome[asset.asset_id] = {
                                "reason": "bind_failed",
                                "message": f"{problem}: {type(e).__name__}: {e}",
                            }
                out.write(records.asset_to_row(asset))
        if layout.table_dir(sd, layout.ASSETS).exists():
            shutil.rmtree(layout.table_dir(sd, layout.ASSETS))
        os.replace(layout.table_dir(tmp, layout.ASSETS), layout.table_dir(sd, layout.ASSETS))
        shutil.rmtree(tmp, ignore_errors=True)
        return {
            "assets_checked": len(first_clip),
            "bound": bound,
            "problems": dict(sorted(problems.items())),
            "binder": binder.name,
            "model": binder.model,
            "assets": outcome,
        }

    def _views(self, asset: Asset, clip) -> list[np.ndarray]:
        from mobjaverse.render import RenderOptions, render_clip

        res = render_clip(clip, asset, RenderOptions(views=self.views, frames=1, size=self.size, textures=False))
        return [res.rgb[k, 0] for k in range(res.rgb.shape[0])]

    def _bind(self, asset: Asset, problem: str, binder, cache: Path, input_dir: Path, clip_id: str) -> Asset:
        from mobjaverse.shards import ShardReader

        f = cache / f"{_safe(asset.asset_id)}.npz"
        if f.exists():
            d = np.load(f)
            png, uvs = d["png"].tobytes(), d["uvs"]
            origin, name, model, created = (str(d[k]) for k in ("uv_origin", "binder", "model", "created_at"))
        else:
            views = []
            if binder.name != "procedural":  # the procedural binder reads the skin only
                views = self._views(asset, ShardReader(input_dir, "clips").clip(clip_id))
            b = binder.bind(asset, views)
            png, uvs, origin, name, model = b.png, b.uvs, b.uv_origin, b.binder, b.model
            created = dt.datetime.fromtimestamp(b.created_at, dt.UTC).isoformat()
            tmp = f.with_name(f".{f.stem}.tmp.npz")
            np.savez(
                tmp,
                png=np.frombuffer(png, np.uint8),
                uvs=uvs,
                uv_origin=origin,
                binder=name,
                model=model,
                created_at=created,
            )
            os.replace(tmp, f)
        mesh = Mesh(
            asset.mesh.vertices, asset.mesh.faces, uvs, (TextureRef(data=png, mime="image/png", name=f"bound:{name}"),)
        )
        meta = {
            **asset.meta,
            "uv_origin": origin,
            "texture_binding": {
                "binder": name,
                "model": model,
                "created_at": created,
                "problem": problem,
                "previous_textures": len(asset.mesh.textures),
            },
        }
        return Asset(asset.asset_id, asset.skeleton, asset.provenance, mesh, asset.skin, meta)

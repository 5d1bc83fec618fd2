"""Generated data: deterministic rigs, clips, assets and shard folders for tests, demos, benchmarks and experiments.

One module per kind of generated thing, each deterministic for its seed and arguments:

- :mod:`.clips`: random trees and stylised creature trees, skeletons, smooth motion, tube meshes, and the clips
  and assets built of them (:func:`make_clip`, :func:`make_asset`); re-exported here.
- :mod:`.creatures`: rigs built like an artist's, labelled with the category a person gives them: one-clip
  creatures (:data:`~.creatures.CREATURES`) and seeded families of many-clip rigs (:data:`~.creatures.RIG_FAMILIES`).
- :mod:`.defects`: ingest folders with the defects the curation stages exist for (:func:`~.defects.make_dataset`).
- :mod:`.topologies`: clip folders for the model: several topologies with a seen/unseen split
  (:func:`~.topologies.write_dataset`), clips without a split, more clips of a folder's training trees.
"""

from __future__ import annotations

from .clips import (
    creature_parents,
    make_asset,
    make_clip,
    random_motion,
    random_parents,
    random_skeleton,
    tube_mesh,
    world_positions,
)

__all__ = [
    "creature_parents",
    "make_asset",
    "make_clip",
    "random_motion",
    "random_parents",
    "random_skeleton",
    "tube_mesh",
    "world_positions",
]

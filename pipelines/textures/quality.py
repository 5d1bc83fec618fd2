"""Which assets need a texture: missing or poor ones, with a reason code for each.

An asset with a mesh is judged (an asset without one is drawn as bone capsules: nothing to texture):

* ``no_texture``: no material image at all; ``no_uvs``: images but no UV coordinates;
* ``texture_unreadable``: no image could be decoded (or it lies outside the asset's folder, or is too big);
* ``texture_small``: the largest image is under ``min_side`` pixels on its short side;
* ``texture_flat``: the image is a single flat colour (per-channel standard deviation under ``flat_std``
  on a 0-255 scale): a placeholder, not a texture.

Anything else is ``ok``.
"""

from __future__ import annotations

import numpy as np

from mobjaverse.data import Asset
from mobjaverse.render.posing import load_texture

OK = "ok"


def texture_problem(asset: Asset, min_side: int = 64, flat_std: float = 2.0) -> str | None:
    """The reason code of a missing or poor texture, ``ok``, or None when the asset has no mesh."""
    mesh = asset.mesh
    if mesh is None or len(mesh.faces) == 0:
        return None
    if not mesh.textures:
        return "no_texture"
    if mesh.uvs is None:
        return "no_uvs"
    img = load_texture(asset)
    if img is None:
        return "texture_unreadable"
    if min(img.shape[:2]) < min_side:
        return "texture_small"
    rgb = img[..., :3].reshape(-1, 3).astype(np.float64)
    if rgb.std(axis=0).max() < flat_std:
        return "texture_flat"
    return OK

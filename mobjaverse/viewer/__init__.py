"""The in-page 3D player of a clip: a three.js bundle (``static/player.js``) and the GLB it plays.

The JavaScript source is ``src/player.js``; three.js and esbuild come from npm with the lock file
(``package-lock.json``) and ``npm ci && npm run build`` (``make viewer``, run by ``make install`` when the
bundle is missing) writes ``static/player.js``. Nothing is fetched at run time: a page loads the bundle
from the server that serves it and the clip's GLB from the same origin. Used by the review app
(``mobjaverse_pipelines.review``) and meant for any page that shows clips.

In a page::

    <script src="player.js"></script>
    MobjaversePlayer.create(element, {url: "clip.glb", fps: 30}).then((player) => ...)
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..data import Asset, Clip

STATIC_DIR = Path(__file__).resolve().parent / "static"
BUNDLE = "player.js"


def bundle_path() -> Path:
    """The built player bundle; FileNotFoundError saying how to build it when missing."""
    p = STATIC_DIR / BUNDLE
    if not p.is_file():
        raise FileNotFoundError(
            f"{p} is missing: build the 3D player with `make viewer` "
            "(npm ci && npm run build in mobjaverse/viewer; needs Node 20 and npm)"
        )
    return p


def clip_glb(clip: Clip, asset: Asset | None = None) -> bytes:
    """The clip as GLB bytes (the project's glTF export), with the asset's skinned mesh when it has one.

    A curated clip's rig may differ from its asset's (joints pruned or collapsed, standardised to a unit box):
    the asset is matched to the clip first (:func:`mobjaverse.render.posing.match_asset`: skin moved to the
    kept joints, mesh moved by the clip's standardisation). An asset that cannot be matched is left out, so
    the player shows the bones.
    """
    from ..render.posing import match_asset
    from ..writers.gltf import write_gltf

    if asset is not None and asset.mesh is not None and len(asset.mesh.vertices):
        try:
            asset = match_asset(asset, clip)
        except ValueError:
            asset = None
    else:
        asset = None
    with tempfile.TemporaryDirectory(prefix="mobjaverse-glb-") as d:
        path = write_gltf(clip, Path(d) / "clip.glb", asset=asset)
        return path.read_bytes()

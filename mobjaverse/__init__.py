"""Mobjaverse builder: a data model, readers, Parquet shard IO and a torch Dataset for rigged, animated assets.

Conventions (docs/conventions.md): right-handed, Y up, metres; unit quaternions scalar first (w, x, y, z);
skeletons topologically sorted with one root at index 0; motion as local rotations and elastic offsets
relative to the rest frames. Heavy optional dependencies (torch, bpy, usd-core) load lazily.
"""

__version__ = "0.1.0"

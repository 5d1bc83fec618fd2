"""The native readers' clip rules on the Blender path's takes (main process).

Blender's glTF importer makes one NLA track per glTF animation, named after it (``Anim_<i>`` when it has no
name, made unique); the Blender path samples one take per track. The native reader names an unnamed
animation ``animation_<i>`` and merges the unnamed, joint-disjoint animations on one timeline that some
exporters write (one per joint) into one clip (``gltf_anim.group_animations``). Here the same rule runs on
the animation table of the file's own JSON (names, target nodes, the key-time ranges its accessors declare),
and the takes of one group are merged joint by joint (each joint from the take that animates it).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

from ..gltf_anim import group_animations

GLB_MAGIC = b"glTF"
MAX_JSON_BYTES = 64 << 20


@dataclass
class AnimationInfo:
    """What the grouping rule needs of one glTF animation (the attributes ``group_animations`` reads)."""

    index: int
    name: str | None
    nodes: set[int] = field(default_factory=set)
    start: float = 0.0
    end: float = 0.0


def _gltf_json(path: Path) -> dict:
    with open(path, "rb") as f:
        head = f.read(20)
        if head[:4] != GLB_MAGIC:
            f.seek(0)
            return json.loads(f.read(MAX_JSON_BYTES))
        length, kind = struct.unpack_from("<I4s", head, 12)
        if kind != b"JSON" or length > MAX_JSON_BYTES:
            raise ValueError("GLB's first chunk is not a JSON chunk of a sane size")
        return json.loads(f.read(length))


def gltf_animations(path: str | Path) -> list[AnimationInfo]:
    """The file's animations with node channels: index, name, target nodes, key-time range (accessor min/max)."""
    doc = _gltf_json(Path(path))
    accessors = doc.get("accessors") or []
    out = []
    for i, anim in enumerate(doc.get("animations") or []):
        samplers = anim.get("samplers") or []
        info = AnimationInfo(i, anim.get("name") if isinstance(anim.get("name"), str) else None)
        lo, hi = [], []
        for ch in anim.get("channels") or []:
            target = ch.get("target") or {}
            if target.get("node") is None or target.get("path") not in ("translation", "rotation", "scale"):
                continue
            info.nodes.add(int(target["node"]))
            sampler = samplers[int(ch["sampler"])]
            acc = accessors[int(sampler["input"])]
            lo += acc.get("min") or []
            hi += acc.get("max") or []
        if info.nodes:
            info.start, info.end = (min(lo), max(hi)) if lo and hi else (0.0, 0.0)
            out.append(info)
    return out


def importer_track_names(anims: list[AnimationInfo], count: int) -> dict[str, int]:
    """Track name Blender's glTF importer gives each animation -> its index (``name or Anim_<i>``, unique)."""
    names: dict[str, int] = {}
    by_index = {a.index: a for a in anims}
    for i in range(count):
        a = by_index.get(i)
        wanted = (a.name if a is not None and a.name else None) or f"Anim_{i}"
        name, n = wanted, 0
        while name in names:
            n += 1
            name = f"{wanted}.{n:03d}"
        names[name] = i
    return names


def gltf_clip_groups(path: str | Path, take_names: list[str]) -> list[tuple[str, list[int]]] | None:
    """Takes grouped and named by the native glTF rule: ``[(clip name, [take positions]), ...]``.

    None when the file's table cannot be matched to the takes (then every take stays its own clip).
    """
    try:
        doc_count = len(_gltf_json(Path(path)).get("animations") or [])
        anims = gltf_animations(path)
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None
    tracks = importer_track_names(anims, doc_count)
    position = {}
    for p, name in enumerate(take_names):
        if name not in tracks:
            return None
        position[tracks[name]] = p
    groups = []
    for group in group_animations([a for a in anims if a.index in position]):
        names = [a.name for a in group if a.name]
        clip_name = names[0] if names else f"animation_{group[0].index}"
        groups.append((clip_name, [position[a.index] for a in group]))
    return groups


def gltf_joint_names(path: str | Path, names: tuple[str, ...]) -> tuple[str, ...]:
    """Joint names as the native reader gives them: an unnamed node ``i`` is ``node<i>`` (Blender: ``Node_<i>``)."""
    try:
        nodes = _gltf_json(Path(path)).get("nodes") or []
    except (OSError, ValueError):
        return names
    out = []
    for name in names:
        i = name[5:] if name.startswith("Node_") else ""
        if i.isdigit() and int(i) < len(nodes) and not nodes[int(i)].get("name"):
            name = f"node{int(i)}"
        out.append(name)
    return tuple(out) if len(set(out)) == len(out) else names

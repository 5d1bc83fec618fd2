"""BVH writer: any clip of the data model to a BVH file that reproduces its joint world positions.

BVH has no rest rotations, so the motion is expressed relative to world-aligned rest frames: the BVH joint
``i`` carries the posed global orientation ``G'_i = m*_i · m_i⁻¹`` (identity at rest), its ``OFFSET`` is the
rest bone ``p_i - p_f``, its local rotation ``G'_f⁻¹ · G'_i`` and, where it has position channels, its local
translation ``(p_i - p_f) + m_i · o_i``. Joint world positions are then exactly the clip's ``p*``.

Layout choices: rotations as intrinsic Euler angles in a fixed ``order`` (default ``ZXY``); six channels on
the root and on every joint with a non-zero elastic offset (or on all joints, ``positions="all"``); a leaf
without position channels becomes an ``End Site`` (its rotation moves no joint position, and
:func:`mobjaverse.readers.bvh.read_bvh` reads an End Site back as a leaf joint at the same place). Lengths are
written in metres (``units="m"``, the default) or centimetres (``units="cm"``, what most BVH tools and mocap
libraries expect), Y up: read the file back with the same ``units``. Frame time is ``1 / fps``.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np

from .. import quat
from ..data import Clip
from ..quat import to_euler


def _names(clip: Clip) -> list[str]:
    raw = clip.skeleton.joint_names or tuple(f"joint{i}" for i in range(clip.skeleton.num_joints))
    out, seen = [], set()
    for i, n in enumerate(raw):
        n = re.sub(r"[\s{}]+", "_", n).strip("_") or f"joint{i}"
        while n in seen:
            n = f"{n}_{i}"
        seen.add(n)
        out.append(n)
    return out


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


#: Length units the writer can use: file units per metre.
UNITS = {"m": 1.0, "cm": 100.0}


def write_bvh(
    clip: Clip,
    path: str | os.PathLike,
    *,
    order: str = "ZXY",
    positions: str = "auto",
    units: str = "m",
    length_scale: float | None = None,
) -> np.ndarray:
    """Write ``clip`` as a BVH file (metres or centimetres, Y up, frame time ``1 / fps``).

    Args:
        clip: any clip (non-identity rest rotations and elastic offsets included).
        path: the output ``.bvh`` file (written to a temporary name, then renamed).
        order: rotation channel order, a permutation of ``XYZ``.
        positions: ``auto`` (position channels on the root and where offsets are non-zero) or ``all``.
        units: ``m`` or ``cm``, the unit of every length in the file.
        length_scale: file units per metre, overriding ``units`` (for a source's own unit).

    Returns:
        ``(J,)`` the clip's joint index of each joint in file order (End Sites included), which is the joint
        order :func:`~mobjaverse.readers.bvh.read_bvh` reads back.
    """
    if positions not in ("auto", "all"):
        raise ValueError(f"positions must be auto or all, got {positions!r}")
    if units not in UNITS:
        raise ValueError(f"units must be one of {sorted(UNITS)}, got {units!r}")
    k = UNITS[units] if length_scale is None else float(length_scale)
    if not 0 < k < float("inf"):
        raise ValueError(f"length_scale must be a positive number, got {length_scale}")
    s, m = clip.skeleton, clip.motion
    parents = s.parents
    rest_rot = s.rest_rotations.astype(np.float64)
    rest_pos = s.rest_positions.astype(np.float64)
    g_rot, _ = clip.world()  # (T, J, 4)
    g_bvh = quat.mul(g_rot, quat.conj(rest_rot))  # world-aligned frames, (T, J, 4)
    par_bvh = np.where((parents >= 0)[None, :, None], g_bvh[:, np.maximum(parents, 0)], quat.identity((), np.float64))
    local = quat.mul(quat.conj(par_bvh), g_bvh)
    bone = k * (rest_pos - np.where((parents >= 0)[:, None], rest_pos[np.maximum(parents, 0)], 0.0))  # (J, 3)
    trans = bone[None] + k * quat.rotate(rest_rot, m.offsets.astype(np.float64))  # (T, J, 3)
    moving = np.any(m.offsets != 0, axis=(0, 2)) | (positions == "all")
    moving[0] = True
    children: list[list[int]] = [[] for _ in parents]
    for k in range(1, len(parents)):
        children[parents[k]].append(k)
    end_site = np.array([not children[k] and not moving[k] and k > 0 for k in range(len(parents))])
    names = _names(clip)

    lines, file_order, columns = ["HIERARCHY"], [], []
    stack: list[tuple[int, int]] = [(0, 0)]  # (joint, depth); children pushed in reverse for index order
    closes: list[int] = []  # depths whose "}" is still owed, innermost last
    while stack:
        k, depth = stack.pop()
        while closes and closes[-1] >= depth:
            lines.append("\t" * closes.pop() + "}")
        ind = "\t" * depth
        file_order.append(k)
        if end_site[k]:
            lines += [f"{ind}End Site", f"{ind}{{", f"{ind}\tOFFSET {_fmt(bone[k])}", f"{ind}}}"]
            continue
        lines += [f"{ind}{'ROOT' if k == 0 else 'JOINT'} {names[k]}", f"{ind}{{", f"{ind}\tOFFSET {_fmt(bone[k])}"]
        chans = [f"{c}rotation" for c in order]
        if moving[k]:
            chans = ["Xposition", "Yposition", "Zposition"] + chans
            columns.append(trans[:, k])
        # Unwrapping the outer angles keeps Euler curves continuous for animation tools; no rotation changes.
        euler = to_euler(local[:, k], order)  # degrees
        euler[:, 0::2] = np.unwrap(euler[:, 0::2], period=360.0, axis=0)
        columns.append(euler)
        lines.append(f"{ind}\tCHANNELS {len(chans)} {' '.join(chans)}")
        closes.append(depth)
        stack += [(c, depth + 1) for c in reversed(children[k])]
    while closes:
        lines.append("\t" * closes.pop() + "}")

    values = np.concatenate(columns, axis=1)  # (T, C)
    buf = io.StringIO()
    buf.write("\n".join(lines) + "\n")
    buf.write(f"MOTION\nFrames: {m.num_frames}\nFrame Time: {1.0 / m.fps:.10g}\n")
    np.savetxt(buf, values, fmt="%.9g", delimiter=" ")
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)
    return np.asarray(file_order, dtype=np.int64)

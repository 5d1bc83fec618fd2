"""BVH (Biovision hierarchy) reader: one clip per file, converted to docs/conventions.md at the boundary.

What it accepts (docs/readers-bvh-npz.md has the full contract):

- Any rotation channel order per joint (``Zrotation Xrotation Yrotation`` ...), read as intrinsic Euler angles:
  ``R = R_c1 · R_c2 · R_c3`` for channels listed left to right (:func:`mobjaverse.quat.from_euler`).
- Position channels on any joint. They give the joint's local translation, *replacing* its ``OFFSET`` (the
  Blender and MotionBuilder reading), so the elastic offset is ``o = translation - OFFSET``; rest rotations
  are identity, so that offset lies in the world-aligned rest frame.
- ``End Site`` blocks become leaf joints named ``<parent>_End`` (no positional data is lost; curation prunes
  zero-weight leaves by policy). Their indices are listed in the clip meta ``bvh_end_sites``.
- Several ``ROOT`` blocks are joined under a synthetic root joint ``BVH_Root`` at the origin with no motion
  (meta ``synthetic_root``), so the single-root invariant holds.
- A ``Frames:`` count that disagrees with the rows that follow: the rows win, with a warning. A partial last
  row is dropped with a warning.

Units and axes: ``units`` in ``auto, m, cm, mm, inch, cmu``; ``auto`` (:func:`detect_units`) takes the CMU
database's unit for its skeletons, else picks by the rest skeleton's size (largest bounding-box side of the
rest joints, file units, :func:`auto_unit_scale`), and records what it measured and which rule decided in
the clip's ``meta["units_evidence"]``. ``up="z"`` maps a Z-up file
to Y-up with ``(x, y, z) -> (x, z, -y)``. Time: source fps is ``1 / Frame Time`` (snapped to an integer when
within 1e-4 relative), kept as ``Provenance.source_fps``; the motion is resampled to ``fps`` (slerp rotations,
lerp translations) unless ``sample_times`` (seconds from the first frame) is given.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import quat
from ..data import Asset, Clip, InvalidData, Motion, Provenance, ReadResult, Skeleton
from ..quat import Z_UP_TO_Y_UP
from .base import DEFAULT_LIMITS, IngestError, Limits, asset_id, check_file, clip_id, sample_grid, sha256_file

log = logging.getLogger(__name__)

#: Longest line accepted (a motion row of 4096 joints x 6 channels is well under this).
MAX_LINE_CHARS = 4 << 20
#: Longest joint name, in tokens, before a missing ``{`` is called a parse error.
MAX_NAME_TOKENS = 16
#: metres per file unit. ``cmu``: the CMU motion capture database's ASF unit (``length 0.45`` of an inch, so one
#: unit is 0.0254 / 0.45 m), which the widely used cgspeed BVH conversion of it keeps.
UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
#: joint names of the cgspeed conversion of the CMU database (the ASF bone names); most must be present, with
#: the zero-length hip joints that only that conversion has, for ``auto`` to pick ``cmu``.
CMU_JOINTS = frozenset(
    {
        "Hips",
        "LHipJoint",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "LeftToeBase",
        "RHipJoint",
        "RightUpLeg",
        "RightLeg",
        "RightFoot",
        "RightToeBase",
        "LowerBack",
        "Spine",
        "Spine1",
        "Neck",
        "Neck1",
        "Head",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "LeftFingerBase",
        "LFingers",
        "LThumb",
        "RightShoulder",
        "RightArm",
        "RightForeArm",
        "RightHand",
        "RightFingerBase",
        "RFingers",
        "RThumb",
    }
)
#: ``auto`` units: (upper bound on the rest skeleton's size in file units, unit). The bounds sit at the
#: geometric means between the sizes a 0.3 to 3 m creature has in neighbouring units.
AUTO_UNITS = ((8.0, "m"), (80.0, "inch"), (800.0, "cm"), (float("inf"), "mm"))
#: Z-up to Y-up: a -90 degree turn about X, (x, y, z) -> (x, z, -y).
_AXIS = {"X": 0, "Y": 1, "Z": 2}


@dataclass
class BvhJoint:
    """One joint of the parsed hierarchy, in file units and axes."""

    name: str
    parent: int
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    channels: list[str] = field(default_factory=list)
    end_site: bool = False


@dataclass
class BvhFile:
    """A parsed BVH file before any conversion: the hierarchy and the raw channel values ``(N, C)``."""

    joints: list[BvhJoint]
    frame_time: float
    values: np.ndarray
    header_frames: int
    synthetic_root: bool = False
    warnings: list[str] = field(default_factory=list)


def _float(tok: str, what: str, path, cut: bool = False) -> float:
    try:
        return float(tok)
    except ValueError:
        raise IngestError(
            "truncated" if cut else "parse_error", f"{what}: {tok[:40]!r} is not a number", path
        ) from None


def _parse_hierarchy(tokens: list[str], path, limits: Limits, complete: bool) -> tuple[list[BvhJoint], bool]:
    """Joints in file (depth-first) order, and whether a synthetic root was added for several ROOTs.

    ``complete`` says whether a MOTION line follows; without one, a bad last token is a cut, not garbage.
    """
    joints: list[BvhJoint] = []
    stack: list[int] = []
    roots = 0
    i, n = 1, len(tokens)

    def need(k: int, what: str) -> None:
        if i + k > n:
            raise IngestError("truncated", f"file ends inside its hierarchy ({what})", path)

    def cut(m: int) -> bool:
        """A bad token at ``m`` is a cut-off one: the last token, with no MOTION line after it."""
        return m == n - 1 and not complete

    while i < n:
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            if (tok == "ROOT") != (not stack):
                raise IngestError("parse_error", f"{tok} at the wrong nesting level (token {i})", path)
            j = i + 1
            while j < n and tokens[j] != "{" and j - i <= MAX_NAME_TOKENS:
                j += 1
            if j >= n:
                raise IngestError("truncated", f"file ends inside its hierarchy ({tok} without '{{')", path)
            if tokens[j] != "{" or j == i + 1:
                raise IngestError("parse_error", f"{tok} at token {i} has no name or no '{{'", path)
            roots += tok == "ROOT"
            joints.append(BvhJoint(" ".join(tokens[i + 1 : j]), stack[-1] if stack else -1))
            stack.append(len(joints) - 1)
            i = j + 1
        elif tok == "End":
            need(3, "End Site")
            if tokens[i + 1] != "Site" or tokens[i + 2] != "{" or not stack:
                raise IngestError("parse_error", f"malformed End Site at token {i}", path)
            joints.append(BvhJoint(f"{joints[stack[-1]].name}_End", stack[-1], end_site=True))
            stack.append(len(joints) - 1)
            i += 3
        elif tok == "OFFSET":
            need(4, "OFFSET")
            if not stack:
                raise IngestError("parse_error", "OFFSET outside a joint", path)
            xyz = [_float(tokens[m], "OFFSET", path, cut(m)) for m in range(i + 1, i + 4)]
            joints[stack[-1]].offset = np.array(xyz)
            i += 4
        elif tok == "CHANNELS":
            need(2, "CHANNELS")
            if not stack or joints[stack[-1]].end_site:
                raise IngestError("parse_error", "CHANNELS outside a joint or inside an End Site", path)
            k = tokens[i + 1]
            if not k.isdigit() or int(k) > 6:
                raise IngestError("parse_error", f"CHANNELS count {k[:20]!r} is not 0 to 6", path)
            need(2 + int(k), "CHANNELS")
            chans = [_channel(tokens[m], path, cut(m)) for m in range(i + 2, i + 2 + int(k))]
            if len(set(chans)) != len(chans):
                raise IngestError("parse_error", f"joint {joints[stack[-1]].name!r} repeats a channel", path)
            joints[stack[-1]].channels = chans
            i += 2 + int(k)
        elif tok == "}":
            if not stack:
                raise IngestError("parse_error", "unbalanced '}' in the hierarchy", path)
            stack.pop()
            i += 1
        else:
            reason = "truncated" if cut(i) else "parse_error"
            raise IngestError(reason, f"unexpected token {tok[:40]!r} in the hierarchy", path)
        limits.check("joints", len(joints), path)

    if stack or not joints:
        raise IngestError("truncated", "file ends inside its hierarchy", path)
    if roots > 1:
        # Every index shifts by one; the old roots (parent -1 + 1 = 0) hang under the synthetic root.
        joints = [BvhJoint("BVH_Root", -1)] + [
            BvhJoint(j.name, j.parent + 1, j.offset, j.channels, j.end_site) for j in joints
        ]
    return joints, roots > 1


def _channel(tok: str, path, cut: bool = False) -> str:
    """Canonical channel name: ``Xrotation`` -> ``Xr``, ``Yposition`` -> ``Yp``."""
    t = tok.lower()
    if len(t) == 9 and t[0] in "xyz" and t[1:] == "rotation":
        return t[0].upper() + "r"
    if len(t) == 9 and t[0] in "xyz" and t[1:] == "position":
        return t[0].upper() + "p"
    raise IngestError("truncated" if cut else "parse_error", f"unknown channel {tok[:40]!r}", path)


def _header_value(line: str | None, key: str, path, last: bool) -> str:
    if line is None or (last and key.lower().startswith(line.strip().lower())):
        raise IngestError("truncated", f"file ends in its motion header (no complete {key!r} line)", path)
    if not line.lower().startswith(key.lower()):
        raise IngestError("parse_error", f"expected {key!r} in the motion header, got {line[:40]!r}", path)
    return line[len(key) :].strip()


def parse_bvh(path: str | os.PathLike, limits: Limits = DEFAULT_LIMITS) -> BvhFile:
    """Parse a BVH file into its hierarchy and raw channel values, checking limits; no conversion."""
    path = Path(path)
    check_file(path, limits)
    with open(path, "rb") as f:
        head = f.read(64).lstrip()
    if not head.upper().startswith(b"HIERARCHY"):
        raise IngestError("parse_error", "not a BVH file (it does not start with HIERARCHY)", path)
    text = path.read_bytes().decode("utf-8", errors="replace")
    lines = text.splitlines()
    if max(map(len, lines), default=0) > MAX_LINE_CHARS:
        raise IngestError("too_large", f"a line is longer than {MAX_LINE_CHARS} characters", path)
    tokens: list[str] = []
    k = 0
    while k < len(lines):
        toks = lines[k].split()
        if toks and toks[0] == "MOTION":
            break
        tokens += toks
        k += 1
    joints, synthetic = _parse_hierarchy(tokens, path, limits, complete=k < len(lines))
    if k >= len(lines):
        raise IngestError("truncated", "file ends after its hierarchy (no MOTION section)", path)
    rest = [ln for ln in lines[k + 1 :] if ln.strip()]
    frames_s = _header_value(rest[0] if rest else None, "Frames:", path, len(rest) == 1)
    time_s = _header_value(rest[1] if len(rest) > 1 else None, "Frame Time:", path, len(rest) == 2)
    if not frames_s.isdigit():
        raise IngestError("parse_error", f"Frames: {frames_s[:40]!r} is not a count", path)
    if len(rest) == 2:  # checked before Frame Time, which may itself be cut short
        reason = "no_animation" if int(frames_s) == 0 else "truncated"
        raise IngestError(reason, f"no motion rows after the header (header says {frames_s})", path)
    frame_time = _float(time_s, "Frame Time", path)
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise IngestError("parse_error", f"Frame Time {frame_time} is not positive", path)
    header_frames, rows = int(frames_s), rest[2:]
    warnings: list[str] = []
    num_channels = sum(len(j.channels) for j in joints)
    if num_channels == 0:
        raise IngestError("no_animation", "the hierarchy has no channels", path)
    split = [r.split() for r in rows]
    if split and len(split[-1]) < num_channels:
        warnings.append(f"partial last motion row ({len(split[-1])} of {num_channels} values) dropped")
        split.pop()
    bad = [n for n, r in enumerate(split) if len(r) != num_channels]
    if bad:
        raise IngestError(
            "parse_error", f"motion row {bad[0]} has {len(split[bad[0]])} values, expected {num_channels}", path
        )
    if not split:
        reason = "no_animation" if header_frames == 0 else "truncated"
        raise IngestError(reason, f"no complete motion rows (header says {header_frames})", path)
    limits.check("frames", len(split), path)
    limits.check("duration_s", round(len(split) * frame_time, 3), path, "motion")
    if header_frames != len(split):
        warnings.append(f"header says Frames: {header_frames} but {len(split)} rows follow; using the rows")
    try:
        values = np.array([v for r in split for v in r], dtype=np.float64).reshape(len(split), num_channels)
    except ValueError as e:
        raise IngestError("parse_error", f"motion data is not numeric ({str(e)[:60]})", path) from None
    if not np.all(np.isfinite(values)):
        rows_bad = np.nonzero(~np.isfinite(values).all(1))[0]
        raise IngestError(
            "non_finite", f"{len(rows_bad)} motion rows hold NaN or infinity (first {rows_bad[0]})", path
        )
    if not all(np.all(np.isfinite(j.offset)) for j in joints):
        raise IngestError("non_finite", "an OFFSET holds NaN or infinity", path)
    return BvhFile(joints, frame_time, values, header_frames, synthetic, warnings)


def local_transforms(bvh: BvhFile) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame local rotations ``(N, J, 4)`` and translations ``(N, J, 3)`` in file units and axes.

    A joint's translation is its position channels where present, its ``OFFSET`` elsewhere.
    """
    n, j = len(bvh.values), len(bvh.joints)
    rot = quat.identity((n, j), np.float64)
    trans = np.broadcast_to(np.stack([jt.offset for jt in bvh.joints]), (n, j, 3)).copy()
    col = 0
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for k, jt in enumerate(bvh.joints):
        order = "".join(c[0] for c in jt.channels if c[1] == "r")
        cols = [col + m for m, c in enumerate(jt.channels) if c[1] == "r"]
        for m, c in enumerate(jt.channels):
            if c[1] == "p":
                trans[:, k, _AXIS[c[0]]] = bvh.values[:, col + m]
        col += len(jt.channels)
        if order:
            groups.setdefault(order, ([], []))
            groups[order][0].append(k)
            groups[order][1].append(cols)
    for order, (idx, cols) in groups.items():
        angles = np.deg2rad(bvh.values[:, np.asarray(cols)])  # (N, g, len(order))
        q = quat.identity(angles.shape[:2], np.float64)
        for m, c in enumerate(order):
            axis = np.zeros(3)
            axis[_AXIS[c]] = 1.0
            q = quat.mul(q, quat.from_axis_angle(np.broadcast_to(axis, angles.shape[:2] + (3,)), angles[..., m]))
        rot[:, idx] = q
    return rot, trans


def auto_unit_scale(size: float) -> tuple[str, float]:
    """The unit ``auto`` picks for a rest skeleton whose largest bounding-box side is ``size`` file units."""
    for bound, unit in AUTO_UNITS:
        if size < bound:
            return unit, UNIT_SCALES[unit]
    return "mm", UNIT_SCALES["mm"]  # pragma: no cover - the last bound is infinite


def detect_units(joints: list[BvhJoint], rest: np.ndarray, up: str) -> tuple[str, dict]:
    """The unit ``auto`` picks for a parsed file, and the evidence: what was measured and which rule decided.

    Rules, in order: a skeleton of the CMU database's cgspeed conversion (its joint names and its zero-length
    hip joints) is in CMU units; otherwise the rest skeleton's largest bounding-box side decides
    (:data:`AUTO_UNITS`). ``rest`` is ``(J, 3)`` rest joint positions in file units and axes.
    """
    parents = np.array([jt.parent for jt in joints])
    bones = np.linalg.norm(rest[1:] - rest[parents[1:]], axis=-1) if len(joints) > 1 else np.zeros(1)
    size = float(np.ptp(rest, axis=0).max())
    height = float(np.ptp(rest[:, 2 if up == "z" else 1]))
    names = {jt.name for jt in joints}
    zero_hips = [jt.name for jt in joints if jt.name in ("LHipJoint", "RHipJoint") and not np.any(jt.offset)]
    if len(names & CMU_JOINTS) >= 0.8 * len(CMU_JOINTS) and len(zero_hips) == 2:
        unit, rule = "cmu", "cmu_skeleton: the joint names and zero-length hip joints of the CMU database's BVH"
    else:
        unit = auto_unit_scale(size)[0]
        bound = next(b for b, u in AUTO_UNITS if u == unit)
        rule = f"skeleton_size: largest rest side {size:.4g} file units, below {bound:g} means {unit}"
    nonzero = bones[bones > 0]
    evidence = {
        "rule": rule,
        "size_file_units": size,
        "height_file_units": height,
        "median_bone_file_units": float(np.median(nonzero)) if len(nonzero) else 0.0,
        "height_m_if": {u: height * s for u, s in UNIT_SCALES.items()},
    }
    return unit, evidence


def resample_local(rot: np.ndarray, trans: np.ndarray, src_fps: float, times: np.ndarray):
    """Resample frames ``k / src_fps``: rotations ``(N, J, 4)`` by slerp, translations ``(N, J, 3)`` by lerp.

    Returns rotations and translations at ``times`` (seconds from frame 0, clamped to the clip) and the
    nearest source frame of each sample, ``(M,)`` int32.
    """
    n = len(rot)
    u = np.clip(np.asarray(times, np.float64) * src_fps, 0, n - 1)
    near = np.abs(u - np.round(u)) < 1e-6
    u = np.where(near, np.round(u), u)
    k0 = np.minimum(np.floor(u).astype(np.int64), n - 1)
    k1 = np.minimum(k0 + 1, n - 1)
    a = (u - k0)[:, None]
    r = quat.slerp(rot[k0], rot[k1], a)  # a (M, 1) broadcasts over joints
    t = trans[k0] * (1 - a[..., None]) + trans[k1] * a[..., None]
    return r, t, np.round(u).astype(np.int32)


def _unique_names(names: list[str]) -> tuple[str, ...]:
    seen: dict[str, int] = {}
    out = []
    for nm in names:
        k = seen.get(nm, 0)
        seen[nm] = k + 1
        out.append(nm if k == 0 else f"{nm}.{k}")
    return tuple(out)


def read_bvh(
    path: str | os.PathLike,
    *,
    fps: float = 30.0,
    limits: Limits = DEFAULT_LIMITS,
    sample_times: np.ndarray | None = None,
    units: str = "auto",
    up: str = "y",
) -> ReadResult:
    """Read a BVH file as one asset (skeleton only) and one clip.

    Args:
        path: the ``.bvh`` file.
        fps: target frame rate of the clip.
        limits: caps on joints, frames, duration and file size.
        sample_times: optional sample times in seconds from the first frame, overriding the ``fps`` grid
            (the clip's ``fps`` is still ``fps``); used by tests to sample at the source's key times.
        units: ``auto`` (:func:`detect_units`; the evidence goes to ``meta["units_evidence"]``) or one of
            :data:`UNIT_SCALES` (``m``, ``cm``, ``mm``, ``inch``, ``cmu``): the file's length unit.
        up: ``y`` or ``z``: the file's up axis.

    Raises:
        IngestError: ``empty_file``, ``truncated``, ``parse_error``, ``non_finite``, ``too_large``,
            ``no_animation``, ``invalid_data``.
    """
    path = Path(path)
    if units not in ("auto", *UNIT_SCALES):
        raise ValueError(f"units must be auto or one of {sorted(UNIT_SCALES)}, got {units!r}")
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    bvh = parse_bvh(path, limits)
    joints = bvh.joints
    parents = np.array([jt.parent for jt in joints], dtype=np.int32)
    offsets = np.stack([jt.offset for jt in joints])
    rest_file = np.zeros_like(offsets)
    for k in range(len(joints)):
        rest_file[k] = offsets[k] + (rest_file[parents[k]] if parents[k] >= 0 else 0)
    if units == "auto":
        unit, evidence = detect_units(joints, rest_file, up)
    else:
        unit, evidence = units, {"rule": "given: units passed to the reader (an ingest --units override)"}
    scale = UNIT_SCALES[unit]
    axes = Z_UP_TO_Y_UP if up == "z" else np.eye(3)
    q_axes = quat.from_matrix(axes)

    rot, trans = local_transforms(bvh)
    # Changing axes conjugates every local rotation; rest frames stay identity (world-aligned).
    rot = quat.mul(quat.mul(q_axes, rot), quat.conj(q_axes))
    trans = scale * trans @ axes.T
    offsets = scale * offsets @ axes.T
    rest_pos = scale * rest_file @ axes.T
    moving = np.array([any(c[1] == "p" for c in jt.channels) for jt in joints])
    elastic = np.where(moving[None, :, None], trans - offsets[None], 0.0)

    fr = 1.0 / bvh.frame_time
    src_fps = float(round(fr)) if round(fr) > 0 and abs(fr - round(fr)) < 1e-4 * fr else fr
    if sample_times is None:
        times = sample_grid(0.0, (len(rot) - 1) / src_fps, fps, None, limits, path, joints=len(joints))
    else:
        times = np.asarray(sample_times)
    if times.ndim != 1 or len(times) == 0:
        raise ValueError(f"sample_times must be a non-empty 1-D array, got shape {times.shape}")
    r, o, src_frames = resample_local(rot, elastic, src_fps, times)

    sha = sha256_file(path)
    prov = Provenance(str(path), sha, "bvh", None, src_fps)
    names = _unique_names([jt.name for jt in joints])
    aid = asset_id(sha)
    try:
        skel = Skeleton(parents, quat.identity((len(joints),)), rest_pos, names)
        clip = Clip(
            clip_id(aid, 0),
            aid,
            path.stem,
            skel,
            Motion(fps, r, o),
            prov,
            None,
            {
                "source_frames": src_frames,
                "units": unit,
                "unit_scale": scale,
                "units_auto": units == "auto",
                "units_evidence": evidence,
                "up_axis": up,
                "source_num_frames": len(rot),
                "source_frame_time": bvh.frame_time,
                "bvh_header_frames": bvh.header_frames,
                "bvh_end_sites": [k for k, jt in enumerate(joints) if jt.end_site],
                "synthetic_root": bvh.synthetic_root,
            },
        )
    except InvalidData as e:
        raise IngestError("invalid_data", f"{e.reason}: {e.message}", path) from e
    for w in bvh.warnings:
        log.warning("%s: %s", path, w)
    asset = Asset(aid, skel, prov, meta={"units": unit, "unit_scale": scale, "up_axis": up})
    return ReadResult([asset], [clip], list(bvh.warnings))

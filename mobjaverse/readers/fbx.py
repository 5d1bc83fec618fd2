"""FBX reader on ufbx: ASCII and binary, FBX 6.x and 7.x, skeletons, skins, every take, in our conventions.

ufbx parses the file and evaluates FBX's own transform model (pre/post-rotation, rotation order, rotation and
scaling pivots and offsets, layered takes). It loads with our axes (Y up, right-handed) and metres as its
target: the file's axis system and ``UnitScaleFactor`` become one transform on the scene's root node, so
every node's world matrix is already in our frame. Scaling inheritance modes other than the default
(Maya's segment scale compensation) are compensated at load (``InheritModeHandling.COMPENSATE``, with
helper nodes where compensation cannot be exact), so a node's world matrix is its parent's times its local
transform, which lets this reader evaluate only the animated nodes' local transforms per frame and compose
the rest itself.

What comes out (docs/readers-fbx.md):

* joints: the limb nodes, every node a skin cluster binds and the animated nodes under them (props),
  arranged by :func:`scene.make_rig`; a file with neither gives a rig of the scene trees that hold
  animation (lights and cameras left out), as a rigid-object rig;
* rest pose: the clusters' bind matrices for the nodes they bind, the nodes below them moved along;
* mesh: every skinned mesh instance, and the unskinned meshes of joints bound rigidly to them, in their bind
  placement, polygons fan-triangulated, UVs per control point, every influence normalised (the 8 largest
  per vertex), material textures embedded or referenced inside the file's folder;
* clips: one per animation stack that moves a joint, over its keys' time range, on the ``fps`` grid.

The ufbx Python binding's objects are not safe to free or to collect (an element fetched twice comes back
without a new reference; Python's cyclic collector crashes on them), so no ufbx object lives in the calling
process: a parser helper forked from it reads the files, keeps every object it touches, never frees, and
sends back plain arrays (see :func:`_extract_in_child`).
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import select
import signal
import threading
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import kinematics, quat
from ..data import Asset, Clip, Mesh, Motion, Provenance, ReadResult, Skeleton, Skin, TextureRef
from . import scene
from .base import (
    DEFAULT_LIMITS,
    IngestError,
    Limits,
    asset_id,
    check_file,
    clip_id,
    read_guarded,
    safe_join,
    sample_grid,
    sha256_file,
)

#: the extra that installs ufbx
EXTRA = "fbx"
#: influences kept per vertex
MAX_INFLUENCES = 8
#: nesting depth of the FBX document ufbx accepts (a hostile file nests without end)
NODE_DEPTH_LIMIT = 256
#: node attribute types that are never joints of a rigid-object rig
_NOT_OBJECTS = {"LIGHT", "CAMERA", "STEREO_CAMERA", "CAMERA_SWITCHER"}


def import_ufbx():
    """The ufbx module, or ImportError naming the extra that installs it."""
    try:
        import ufbx
    except ImportError as e:
        raise ImportError(f"the FBX reader needs ufbx: pip install 'mobjaverse[{EXTRA}]' ({e})") from None
    return ufbx


def read_fbx(path, *, fps: float = 30.0, limits: Limits = DEFAULT_LIMITS, sample_times=None, **_options) -> ReadResult:
    """Read one FBX file (any version ufbx parses: 6.x and 7.x, ASCII or binary).

    Args:
        path: the ``.fbx`` file; textures it references must lie inside its folder.
        fps: the output frame rate; each take is sampled on this grid from its first key.
        limits: caps on untrusted input, checked before the matching work.
        sample_times: explicit sample times in seconds (tests), instead of the ``fps`` grid.

    Returns:
        One asset (rig, mesh, skin) and one clip per animation stack that moves a joint.

    Raises:
        IngestError: ``empty_file``, ``truncated``, ``parse_error``, ``unsupported_format``, ``too_large``,
            ``uri_escape``, ``no_skeleton``, ``no_animation``, ``non_finite``, ``out_of_memory``,
            ``worker_crashed`` (the parser helper died on the file).
    """
    path = Path(path)
    return read_guarded(path, "FBX", _read, path, fps, limits, sample_times, sample_times=sample_times)


@dataclass
class _Data:
    """Everything read from the scene, as plain arrays (no ufbx object)."""

    version: int
    source_fps: float
    names: list[str]
    parents: np.ndarray  # (N,) hierarchy parents, the scene root's children at -1
    members: list[int]
    object_rig: bool
    rig_name: str
    rest: np.ndarray | None = None  # (J, 4, 4)
    rig: scene.Rig | None = None
    clips: list[tuple[str, dict, np.ndarray]] = field(default_factory=list)  # name, meta, (T, J, 4, 4)
    vertices: list[np.ndarray] = field(default_factory=list)
    faces: list[np.ndarray] = field(default_factory=list)
    uvs: list[np.ndarray | None] = field(default_factory=list)
    influences: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # v, j, w
    textures: list[TextureRef] = field(default_factory=list)
    mesh_names: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _read(path: Path, fps: float, limits: Limits, sample_times) -> ReadResult:
    check_file(path, limits)
    ufbx = import_ufbx()
    holder: list[str] = []
    # the file's hash is taken here while the helper parses it
    data = _extract_in_child(ufbx, path, fps, limits, sample_times, lambda: holder.append(sha256_file(path)))
    return _build(path, holder[0] if holder else sha256_file(path), fps, data)


#: how often the parent looks at the helper while it waits (a time limit raised into it lands within this)
_POLL_S = 0.05
#: a helper retires after this many reads, or once it has grown this much (the objects it keeps are never freed)
HELPER_MAX_READS = 500
HELPER_MAX_GROWTH = 512 << 20


def _extract_in_child(ufbx, path: Path, fps, limits: Limits, sample_times, meanwhile=None) -> _Data:
    """:func:`_extract` in a helper process of this one, which sends back plain arrays and never frees.

    The binding's objects are not safe to free or to collect (an element fetched twice is returned without a
    new reference, and the cyclic collector crashes on them), so no ufbx object ever lives in the calling
    process. A helper, forked at the first read (and again after a fork of this process), reads with the
    collector off, keeps every object it touched and pickles the result (or the failure's reason and message)
    back; it retires after :data:`HELPER_MAX_READS` reads or :data:`HELPER_MAX_GROWTH` bytes of growth, and the
    next read starts a fresh one. ``meanwhile`` runs here while the helper works.
    A crash of the helper costs this file only (``worker_crashed``); a time limit
    raised into the waiting caller, or any other exception, kills it. With a memory allowance on the read
    (``IngestOptions.native_memory_mb``, seen through :func:`mobjaverse.tasks.watchdog.current_allowance`) the
    helper's address space is capped at its size at start plus that allowance, so a file that makes ufbx
    allocate without end fails as ``out_of_memory`` there instead of growing unseen by the caller's watchdog.
    """
    allowance = _memory_allowance()
    with _HELPER_LOCK:
        global _helper
        h = _helper
        if h is None or h.owner != os.getpid() or h.allowance != allowance or not h.alive:
            if h is not None and h.owner == os.getpid():
                h.stop()
            h = _helper = _Helper(ufbx, allowance)
        ok = False
        try:
            try:
                reply = h.call((path, fps, limits, sample_times), meanwhile)
            except BrokenPipeError:  # the helper ended between two reads (killed from outside): a fresh one
                h.stop()
                h = _helper = _Helper(ufbx, allowance)
                reply = h.call((path, fps, limits, sample_times), meanwhile)
            ok = True
        finally:
            if not ok:
                h.stop()
                _helper = None
    if reply is None:
        raise IngestError("worker_crashed", f"the FBX parser process died on this file ({h.exit_text()})", path)
    kind, payload = reply
    if kind == "ok":
        return payload
    if kind == "ingest":
        raise IngestError(payload[0], payload[1], path)
    raise RuntimeError(payload)


class _Helper:
    """One helper process and the two pipes to it (length-prefixed pickles)."""

    def __init__(self, ufbx, allowance: int):
        self.owner = os.getpid()
        self.allowance = allowance
        self.status: int | None = None
        req_r, req_w = os.pipe()
        rep_r, rep_w = os.pipe()
        _widen(rep_w)
        pid = os.fork()
        if pid == 0:  # the helper: never returns
            os.close(req_w)
            os.close(rep_r)
            _serve(ufbx, req_r, rep_w, allowance)
        os.close(req_r)
        os.close(rep_w)
        self.pid, self.req, self.rep = pid, req_w, rep_r

    @property
    def alive(self) -> bool:
        return self.status is None

    def call(self, request, meanwhile=None) -> tuple | None:
        """The helper's reply to ``request``; None when it died (its exit status is kept)."""
        _send(self.req, request)
        if meanwhile is not None:
            meanwhile()
        reply = _receive(self.rep, wait=True)
        if reply is None:
            self._reap()
            return None
        kind, payload, retire = reply
        if retire:
            self._reap()
        return kind, payload

    def _reap(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.req)
        with contextlib.suppress(OSError):
            os.close(self.rep)
        with contextlib.suppress(ChildProcessError):
            _, self.status = os.waitpid(self.pid, 0)
        if self.status is None:
            self.status = 0

    def stop(self) -> None:
        if self.alive:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            self._reap()

    def exit_text(self) -> str:
        st = self.status or 0
        return f"signal {os.WTERMSIG(st)}" if os.WIFSIGNALED(st) else f"exit code {os.waitstatus_to_exitcode(st)}"


_HELPER_LOCK = threading.Lock()
_helper: _Helper | None = None


def stop_helper() -> None:
    """End this process's parser helper, if any (the next read starts a fresh one)."""
    global _helper
    with _HELPER_LOCK:
        if _helper is not None and _helper.owner == os.getpid():
            _helper.stop()
        _helper = None


#: the reply pipe's capacity: a reply of a few hundred kilobytes goes through without the helper waiting on
#: the caller chunk by chunk (Linux's default is 64 KiB; the system's maximum, 1 MiB by default, caps it)
PIPE_BYTES = 1 << 20


def _widen(fd: int) -> None:
    import fcntl

    with contextlib.suppress(OSError, AttributeError):
        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)


def _send(fd: int, obj) -> None:
    blob = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(len(blob).to_bytes(8, "little") + blob)
    while view:
        view = view[os.write(fd, view) :]


def _receive(fd: int, wait: bool):
    """One message from ``fd``; None at end of file. ``wait``: poll, so an exception raised into this thread
    (a time limit) lands while it waits."""
    head = _read_exactly(fd, 8, wait)
    if head is None:
        return None
    body = _read_exactly(fd, int.from_bytes(head, "little"), wait)
    return None if body is None else pickle.loads(body)


def _read_exactly(fd: int, n: int, wait: bool) -> bytes | None:
    chunks, got = [], 0
    poller = None
    if wait:  # poll, not select: a process with many open files may hold descriptors past FD_SETSIZE
        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLHUP | select.POLLERR)
    while got < n:
        if poller is not None and not poller.poll(_POLL_S * 1000):
            continue
        block = os.read(fd, min(n - got, 1 << 22))
        if not block:
            return None
        chunks.append(block)
        got += len(block)
    return b"".join(chunks)


#: in the helper, where the objects of every read stay referenced until the process ends
_KEPT: list[list] = []


def _serve(ufbx, req: int, rep: int, allowance: int) -> None:
    code = 0
    try:
        gc.disable()
        start = _vm_size()
        budget = HELPER_MAX_GROWTH
        if allowance > 0:  # what it keeps must leave each read most of its allowance
            _cap_address_space(start + allowance)
            budget = min(budget, allowance // 4)
        for n in range(1, HELPER_MAX_READS + 1):
            request = _receive(req, wait=False)
            if request is None:
                break
            path, fps, limits, sample_times = request
            keep: list = []  # every ufbx object the read touches: never freed, the process ends with os._exit
            _KEPT.append(keep)
            try:
                kind, payload = "ok", _extract(ufbx, path, fps, limits, sample_times, keep)
            except BaseException as e:  # noqa: BLE001  everything goes back as a reason and message
                err = _converted(ufbx, e, path)
                kind, payload = (
                    ("ingest", (err.reason, err.message)) if isinstance(err, IngestError) else ("bug", str(err))
                )
            grown = _vm_size() - start
            retire = n == HELPER_MAX_READS or grown > budget or (kind == "ingest" and payload[0] == "out_of_memory")
            _send(rep, (kind, payload, retire))
            if retire:
                break
    except BaseException:  # noqa: BLE001  nothing may run the caller's code in this process
        code = 1
        with contextlib.suppress(BaseException):
            os.write(2, traceback.format_exc().encode(errors="replace"))
    finally:
        os._exit(code)


def _vm_size() -> int:
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _memory_allowance() -> int:
    """Bytes the enclosing ingest guard allows this read (0: none)."""
    from ..tasks import watchdog

    return watchdog.current_allowance()


def _cap_address_space(cap: int) -> None:
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))


def _converted(ufbx, e: BaseException, path: Path) -> BaseException:
    if isinstance(e, IngestError):
        return IngestError(e.reason, e.message, path)
    if isinstance(e, ufbx.UfbxError):
        return _load_error(ufbx, e, path)
    if isinstance(e, MemoryError):
        return IngestError("out_of_memory", "the FBX parser ran out of its memory allowance", path)
    if isinstance(e, (TypeError, AttributeError, KeyError, IndexError, ValueError, OverflowError)):
        return IngestError("parse_error", f"malformed FBX: {type(e).__name__}: {e}", path)
    if not isinstance(e, Exception):  # KeyboardInterrupt, SystemExit, the ingest guard's timeout
        return type(e)(*e.args)
    # a bug: its text survives, its frames (holding scene objects) do not
    return RuntimeError(f"{path}: FBX reader error: {''.join(traceback.format_exception(e))}")


def _load_error(ufbx, e: Exception, path: Path) -> IngestError:
    text = str(e) or type(e).__name__
    table = [
        ("EmptyFileError", "empty_file"),
        ("TruncatedFileError", "truncated"),
        ("UnrecognizedFileFormatError", "parse_error"),
        ("UnsupportedVersionError", "unsupported_format"),
        ("NodeDepthLimitError", "too_large"),
        ("MemoryLimitError", "too_large"),
        ("AllocationLimitError", "too_large"),
        ("OutOfMemoryError", "out_of_memory"),
        ("FileNotFoundError", "not_found"),
    ]
    for cls, reason in table:
        if isinstance(e, getattr(ufbx, cls, ())):
            if cls == "UnrecognizedFileFormatError":
                text = "not an FBX file (no binary or ASCII FBX header)"
            return IngestError(reason, text, path)
    return IngestError("parse_error", f"malformed FBX: {text}", path)


def _mat(m) -> np.ndarray:
    """A ufbx ``Matrix`` (four column vectors) -> ``(4, 4)``."""
    out = np.eye(4)
    out[:3, :4] = np.asarray(m, dtype=np.float64).reshape(4, 3).T
    return out


def _buf(keep: list, obj, dtype, width: int) -> np.ndarray:
    """A copy of a ufbx list that exports a buffer (the list kept referenced while it is read)."""
    keep.append(obj)
    return np.array(np.asarray(obj, dtype=dtype).reshape(-1, width))


def _ints(keep: list, obj, dtype=np.int64) -> np.ndarray:
    """A ufbx integer or real list as an array (the list kept referenced while it is read)."""
    keep.append(obj)
    return np.fromiter(obj, dtype=dtype, count=len(obj))


def _items(keep: list, container) -> list:
    """The elements of a ufbx list, the list object kept referenced with them (they point into it)."""
    keep.append(container)
    out = list(container)
    keep.append(out)
    return out


def _extract(ufbx, path: Path, fps, limits: Limits, sample_times, keep: list) -> _Data:
    axes = ufbx.CoordinateAxes(
        ufbx.CoordinateAxis.POSITIVE_X, ufbx.CoordinateAxis.POSITIVE_Y, ufbx.CoordinateAxis.POSITIVE_Z
    )
    sc = ufbx.load_file(
        str(path),
        target_axes=axes,
        target_unit_meters=1.0,
        space_conversion=ufbx.SpaceConversion.TRANSFORM_ROOT,
        inherit_mode_handling=ufbx.InheritModeHandling.COMPENSATE,
        load_external_files=False,
        node_depth_limit=NODE_DEPTH_LIMIT,
    )
    keep.append(sc)
    nodes = _items(keep, sc.nodes)
    limits.check("nodes", len(nodes), path)
    meta = sc.metadata
    keep.append(meta)
    version = int(meta.version)
    settings = sc.settings
    keep.append(settings)
    src_fps = float(settings.frames_per_second) or 24.0
    n_nodes = len(nodes)
    up = np.full(n_nodes, -1, dtype=np.int64)  # parents for evaluation (the scene root included)
    roots = set()
    names, kinds = [], []
    for k, n in enumerate(nodes):
        par = n.parent
        keep.append(par)
        up[k] = -1 if par is None else int(par.typed_id)
        if n.is_root:
            roots.add(k)
        names.append(n.name or f"node{k}")
        kinds.append(n.attrib_type.name)
    parents = np.where(np.isin(up, list(roots)), -1, up)
    for r in roots:
        parents[r] = -1
    depth = scene.validated_depths(parents, path)
    h = scene.Hierarchy(parents, depth, [], np.zeros((0, 4, 4)), names)

    # skins: bind matrices and the nodes they bind
    meshes = _items(keep, sc.meshes)
    bind: dict[int, np.ndarray] = {}
    skinned = []
    for m in meshes:
        keep.append(m)
        skins = _items(keep, m.skin_deformers)
        clusters = []
        for sk in skins:
            cl = _items(keep, sk.clusters)
            clusters += cl
        if clusters:
            skinned.append((m, clusters))
        for c in clusters:
            bn = c.bone_node
            keep.append(bn)
            if bn is not None:
                bind.setdefault(int(bn.typed_id), _mat(c.bind_to_world))
    takes = _scan_takes(ufbx, sc, nodes, keep)
    moving = set().union(*(t.keys for t in takes)) if takes else set()
    members = [k for k in range(n_nodes) if k not in roots and (kinds[k] == "BONE" or k in bind)]
    object_rig = not members
    if object_rig:  # the trees that hold animation (all of them when nothing moves), lights and cameras left out
        objects = [k for k in range(n_nodes) if k not in roots and kinds[k] not in _NOT_OBJECTS]
        tops = {_top(parents, k) for k in objects if k in moving}
        members = [k for k in objects if not tops or _top(parents, k) in tops]
    else:  # props: animated nodes under a joint (a mesh parented to a bone), with the nodes between
        members += _props(parents, set(members), moving, kinds)
    if not members:
        raise IngestError("no_skeleton", "no limb node, skin cluster or scene node to make joints of", path)
    limits.check("joints", len(members), path)
    data = _Data(version, src_fps, names, parents, members, object_rig, "")
    rig = scene.make_rig(h, members, path)
    data.rig = rig
    data.rig_name = _rig_name(h, rig, object_rig)
    if object_rig and moving & set(members):  # Blender names an object's action after the object it moves
        data.rig_name = names[min(moving & set(members))]

    # rest pose: scene placement, with the clusters' bind matrices and what hangs under them moved along
    needed = h.closure([n for n in rig.nodes if n != scene.SYNTHETIC])
    default = {}
    for k in needed:
        default[k] = _mat(nodes[k].node_to_world)
    fix = {k: bind[k] @ np.linalg.inv(default[k]) for k in bind if k in default}
    rest = np.broadcast_to(np.eye(4), (len(rig.nodes), 4, 4)).copy()
    for j, k in enumerate(rig.nodes):
        if k == scene.SYNTHETIC:
            continue
        a = k
        while a >= 0 and a not in fix:
            a = int(parents[a])
        rest[j] = default[k] if a < 0 else fix[a] @ default[k]
    data.rest = rest

    _read_mesh(data, ufbx, path, nodes, skinned, meshes, rig, bind, limits, keep)
    _read_clips(data, ufbx, path, takes, nodes, up, needed, rig, fps, limits, sample_times, keep)
    return data


@dataclass
class _Take:
    """An animation stack: its ufbx objects (kept alive by ``keep``), layer names, and per animated node the
    time range of its keys."""

    stack: object
    name: str
    layers: list[str]
    keys: dict[int, tuple[float, float]]


def _scan_takes(ufbx, sc, nodes, keep: list) -> list[_Take]:
    """Every stack, with the nodes its curves move (curves that have keys, on any property of a node)."""
    node_of = {}
    for k, n in enumerate(nodes):
        node_of[int(n.element_id)] = k
    out = []
    for stack in _items(keep, sc.anim_stacks):
        keys: dict[int, tuple[float, float]] = {}
        layer_names = []
        for layer in _items(keep, stack.layers):
            layer_names.append(layer.name)
            for ap in _items(keep, layer.anim_props):
                element = ap.element
                keep.append(element)
                k = node_of.get(int(element.element_id))
                if k is None:
                    continue
                value = ap.anim_value
                keep.append(value)
                curves = value.curves
                keep.append(curves)
                for curve in curves:
                    keep.append(curve)
                    if curve is None:
                        continue
                    kf = curve.keyframes
                    keep.append(kf)
                    if len(kf):
                        lo, hi = keys.get(k, (np.inf, -np.inf))
                        keys[k] = (min(lo, float(curve.min_time)), max(hi, float(curve.max_time)))
        out.append(_Take(stack, stack.name or "Take", layer_names, keys))
    return out


def _top(parents: np.ndarray, k: int) -> int:
    while parents[k] >= 0:
        k = int(parents[k])
    return k


def _props(parents: np.ndarray, members: set[int], moving: set[int], kinds: list[str]) -> list[int]:
    """Animated nodes (not lights or cameras) below a member, and the nodes between them and that member."""
    extra: set[int] = set()
    for k in sorted(moving - members):
        if kinds[k] in _NOT_OBJECTS:
            continue
        chain, a = [], k
        while a >= 0 and a not in members:
            chain.append(a)
            a = int(parents[a])
        if a >= 0:
            extra.update(chain)
    return sorted(extra)


def _rig_name(h: scene.Hierarchy, rig: scene.Rig, object_rig: bool) -> str:
    """The name Blender's importer gives the armature: the node above the root limb nodes, else ``Armature``."""
    root = rig.nodes[0]
    if root == scene.SYNTHETIC:
        return "Armature"
    if rig.added_root or object_rig:
        return h.names[root]
    p = int(h.parents[root])
    return h.names[p] if p >= 0 else "Armature"


def _read_mesh(data: _Data, ufbx, path, nodes, skinned, meshes, rig, bind, limits: Limits, keep) -> None:
    joint_of = rig.joint_of()
    chosen = []
    for m, clusters in skinned:
        inst = _items(keep, m.instances)
        for node in inst:
            chosen.append((m, clusters, node))
    skinned_meshes = {int(m.typed_id) for m, _ in skinned}
    # rigid objects and props: the unskinned meshes of the rig's nodes, bound to their node
    rigid = []
    for m in meshes:
        if int(m.typed_id) in skinned_meshes:
            continue
        for node in _items(keep, m.instances):
            if int(node.typed_id) in joint_of:
                rigid.append((joint_of[int(node.typed_id)], len(rigid), m, node))
    chosen += [(m, [], node) for _, _, m, node in sorted(rigid, key=lambda e: e[:2])]  # in joint order
    total_v = total_f = 0
    for m, _, _ in chosen:
        total_v += int(m.num_vertices)
        total_f += int(m.num_triangles)
    limits.check("vertices", total_v, path, "meshes")
    limits.check("faces", total_f, path, "meshes")
    seen_tex: set[int] = set()
    for m, clusters, node in chosen:
        keep.append(node)
        v = _buf(keep, m.vertices, np.float64, 3)
        if clusters:  # the mesh where the skin was bound: the bone's bind matrix after geometry-to-bone
            g = _mat(clusters[0].bind_to_world) @ _mat(clusters[0].geometry_to_bone)
        else:
            g = _mat(node.geometry_to_world)
        v = v @ g[:3, :3].T + g[:3, 3]
        idx = _ints(keep, m.vertex_indices)
        fl = _buf(keep, m.faces, np.int64, 2)
        data.faces.append(_triangulate(idx, fl))
        data.vertices.append(v)
        uv = m.vertex_uv
        keep.append(uv)
        if uv.exists and len(idx):
            values = _buf(keep, uv.values, np.float64, 2)
            uidx = _ints(keep, uv.indices)
            per_vertex = np.zeros((len(v), 2))
            first = np.unique(idx, return_index=True)
            per_vertex[first[0]] = values[uidx[first[1]]]
            data.uvs.append(per_vertex)
        else:
            data.uvs.append(None)
        data.mesh_names.append(node.name)
        vv, jj, ww = [], [], []
        for c in clusters:
            bn = c.bone_node
            keep.append(bn)
            if bn is None or int(bn.typed_id) not in joint_of:
                continue
            cv = _ints(keep, c.vertices)
            cw = _ints(keep, c.weights, np.float64)
            vv.append(cv)
            ww.append(cw)
            jj.append(np.full(len(cv), joint_of[int(bn.typed_id)], dtype=np.int64))
        if not clusters:
            vv.append(np.arange(len(v)))
            jj.append(np.full(len(v), joint_of[int(node.typed_id)]))
            ww.append(np.ones(len(v)))
        if vv:
            data.influences.append((np.concatenate(vv), np.concatenate(jj), np.concatenate(ww)))
        else:
            data.influences.append((np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)))
        mats = _items(keep, m.materials)
        for mat in mats:
            keep.append(mat)
            mts = _items(keep, mat.textures)
            for mt in mts:
                tex = mt.texture
                keep.append(tex)
                if tex is None or int(tex.typed_id) in seen_tex:
                    continue
                seen_tex.add(int(tex.typed_id))
                ref = _texture(tex, path)
                if ref is not None:
                    data.textures.append(ref)


def _texture(tex, path: Path) -> TextureRef | None:
    """An embedded texture's bytes, or its relative file name checked to stay inside the file's folder."""
    content = bytes(tex.content or b"")
    name = tex.name or None
    if content:
        return TextureRef(data=content, name=name)
    rel = (tex.relative_filename or "").replace("\\", "/")
    if not rel:
        absolute = tex.filename or tex.absolute_filename
        if absolute:
            safe_join(path.parent, absolute.replace("\\", "/"), path)  # an absolute path: refused
        return None
    target = safe_join(path.parent, rel, path)
    return TextureRef(uri=target.relative_to(path.parent.resolve()).as_posix(), name=name)


def _triangulate(idx: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Fan triangles ``(F, 3)`` of control-point indices from polygons ``(begin, count)`` over ``idx``."""
    counts = faces[:, 1]
    ok = counts >= 3
    begin, counts = faces[ok, 0], counts[ok]
    if not len(begin):
        return np.zeros((0, 3), np.int64)
    per = counts - 2
    first = np.repeat(begin, per)
    k = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
    tri = np.stack([first, first + k + 1, first + k + 2], axis=1)
    if tri.max() >= len(idx):
        raise IngestError("parse_error", "a polygon runs past the mesh's index list", None)
    return idx[tri]


def _read_clips(data: _Data, ufbx, path, takes, nodes, up, needed, rig, fps, limits: Limits, sample_times, keep):
    needed_set = set(needed)
    for take in takes:
        animated = {k: r for k, r in take.keys.items() if k in needed_set}
        if not animated:
            continue
        lo = min(r[0] for r in animated.values())
        hi = max(r[1] for r in animated.values())
        times = sample_grid(lo, hi, fps, sample_times, limits, path, joints=len(needed))
        anim = take.stack.anim
        keep.append(anim)
        world = _evaluate(ufbx, nodes, up, needed_set, set(animated), anim, times, keep)
        out = np.broadcast_to(np.eye(4), (len(times), len(rig.nodes), 4, 4)).copy()
        for j, k in enumerate(rig.nodes):
            if k != scene.SYNTHETIC:
                out[:, j] = world[k]
        if len(take.layers) == 1 and take.layers[0] != take.name:
            name = f"{data.rig_name}|{take.name}|{take.layers[0]}"
        else:
            name = f"{data.rig_name}|{take.name}"
        meta = {
            "source_take": take.name,
            "layers": take.layers,
            "start_time_s": float(times[0]),
            "source_frame_start": float(lo * data.source_fps),
            "source_frame_end": float(hi * data.source_fps),
            "fbx_version": data.version,
        }
        data.clips.append((name, meta, out))


def _evaluate(ufbx, nodes, up, needed: set[int], animated: set[int], anim, times, keep) -> dict[int, np.ndarray]:
    """World matrices ``(T, 4, 4)`` of ``needed`` nodes: animated locals evaluated by ufbx, composed here.

    A static node under static parents keeps one ``(4, 4)`` matrix; only below an animated node do the
    products run per frame.
    """
    order = sorted(needed, key=lambda k: _depth(up, k))
    moving = [k for k in order if k in animated]
    ts = [float(t) for t in times]
    trs = np.empty((len(moving), len(ts), 10))
    evaluate = ufbx.evaluate_transform
    for i, k in enumerate(moving):
        node = nodes[k]
        row = trs[i]
        for f, t in enumerate(ts):
            tr = evaluate(anim, node, t)
            row[f, :3] = tr.translation
            row[f, 3:7] = tr.rotation
            row[f, 7:] = tr.scale
    locals_ = quat.compose_matrix(trs[..., :3], quat.from_xyzw(trs[..., 3:7]), trs[..., 7:]) if moving else None
    slot = {k: i for i, k in enumerate(moving)}
    world: dict[int, np.ndarray] = {}
    for k in order:
        p = int(up[k])
        if k in slot:
            local = locals_[slot[k]]
        else:
            local = _mat(nodes[k].node_to_parent)
        if p < 0:
            world[k] = _mat(nodes[k].node_to_world)
            continue
        if p not in world:
            world[p] = _mat(nodes[p].node_to_world)
        parent = world[p]
        if k not in slot and parent.ndim == 2:  # static under static: the scene's own placement
            world[k] = _mat(nodes[k].node_to_world)
        else:
            world[k] = parent @ local
    t_count = len(ts)
    return {k: np.broadcast_to(w, (t_count, 4, 4)) if w.ndim == 2 else w for k, w in world.items()}


def _depth(up, k: int) -> int:
    d = 0
    while up[k] >= 0:
        k = int(up[k])
        d += 1
    return d


def _build(path: Path, sha: str, fps: float, data: _Data) -> ReadResult:
    rig = data.rig
    rest_q, rest_p = scene.rest_from_matrices(data.rest)
    skel = Skeleton(rig.parents, rest_q, rest_p, rig.names)
    aid = asset_id(sha)
    prov = Provenance(str(path), sha, "fbx", None, data.source_fps)
    mesh = skin = None
    if data.vertices:
        offsets = np.cumsum([0] + [len(v) for v in data.vertices])
        verts = np.concatenate(data.vertices)
        faces = np.concatenate([f + o for f, o in zip(data.faces, offsets[:-1], strict=True)])
        uvs = None
        if all(u is not None for u in data.uvs):
            uvs = np.concatenate(data.uvs)
        mesh = Mesh(verts, faces, uvs, tuple(data.textures))
        vv = np.concatenate([i[0] + o for i, o in zip(data.influences, offsets[:-1], strict=True)])
        jj = np.concatenate([i[1] for i in data.influences])
        ww = np.concatenate([i[2] for i in data.influences])
        if len(vv):
            skin = _sparse_skin(len(verts), vv, jj, ww, skel.num_joints)
    meta = {
        "rig_kind": "objects" if data.object_rig else "skeleton",
        "rig_name": data.rig_name,
        "added_root": rig.added_root,
        "mesh_objects": data.mesh_names,
        "fbx_version": data.version,
    }
    asset = Asset(aid, skel, prov, mesh, skin, meta)
    weight = asset.joint_skin_weight
    clips = []
    for c, (name, cmeta, world) in enumerate(data.clips):
        r, o = kinematics.inverse_matrices(skel.parents, skel.rest_rotations, skel.rest_positions, world)
        motion = Motion(fps, quat.normalize(r), o)
        clips.append(
            Clip(clip_id(aid, c), aid, name, skel, motion, prov, weight, {**cmeta, "source_fps": data.source_fps})
        )
    warnings = list(data.warnings)
    if not clips:
        if skin is None:
            raise IngestError(
                "no_animation",
                "no take moves a joint, and no skinned mesh: "
                f"a bare skeleton ({data.rig_name} ({skel.num_joints} joints))",
                path,
            )
        warnings.append("rigged and skinned but not animated: assets only, no clips")
    return ReadResult([asset], clips, warnings)


def _sparse_skin(n: int, vv: np.ndarray, jj: np.ndarray, ww: np.ndarray, num_joints: int) -> Skin:
    """``(n, 8)`` influences from ``(vertex, joint, weight)`` triples: a joint's weights on one vertex summed,
    the largest 8 kept."""
    keep = (ww > 0) & (vv >= 0) & (vv < n)
    vv, jj, ww = vv[keep], jj[keep], ww[keep]
    key = vv * num_joints + jj
    uniq, inv = np.unique(key, return_inverse=True)
    wsum = np.bincount(inv, ww)
    uv, uj = uniq // num_joints, uniq % num_joints
    order = np.lexsort((-wsum, uv))
    uv, uj, wsum = uv[order], uj[order], wsum[order]
    starts = np.searchsorted(uv, uv, side="left")
    rank = np.arange(len(uv)) - starts
    sel = rank < MAX_INFLUENCES
    joints = np.zeros((n, MAX_INFLUENCES), np.int32)
    weights = np.zeros((n, MAX_INFLUENCES), np.float32)
    joints[uv[sel], rank[sel]] = uj[sel]
    weights[uv[sel], rank[sel]] = wsum[sel]
    return Skin(joints, weights, num_joints)

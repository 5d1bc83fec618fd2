"""The Blender worker: a long-lived process run by the Blender environment's python (bpy + numpy only).

Started by :class:`mobjaverse.readers.blender.pool.BlenderPool` by file path, never imported by the main
process. Protocol, one JSON object per line:

- the worker writes ``{"ready": true, "blender": "5.0.1", "startup_s": ...}`` once ``bpy`` is imported;
- the pool writes a job ``{"seq": 3, "path": ..., "fps": 30.0, "out": ".../3.npz", "log": ".../3.log",
  "limits": {...}}`` and the worker answers ``{"seq": 3, "ok": true, "elapsed_s": ...}`` after writing the
  ``.npz``, or ``{"seq": 3, "ok": false, "reason": ..., "message": ...}``;
- ``{"cmd": "quit"}`` or end of input stops it.

Answers go to a private copy of the original stdout; file descriptors 1 and 2 (where Blender and its
importers print) are pointed at the job's log file while it runs, so nothing Blender prints can break
the protocol, and each asset's log is kept. The scene is reset to factory settings after every asset.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import traceback

HOOK_PREFIX = b"MOBJAVERSE-TEST-HOOK:"


def _vm_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _limit_memory(memory_mb: int) -> None:
    """Cap the address space at what Blender already maps plus ``memory_mb``: a runaway asset gets MemoryError."""
    if memory_mb <= 0:
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = _vm_bytes() + memory_mb * (1 << 20)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))


def _run_hook(path: str) -> None:
    """Test hooks (only with ``--test-hooks``): a file whose content names what the worker should do."""
    with open(path, "rb") as f:
        head = f.read(64)
    if not head.startswith(HOOK_PREFIX):
        return
    action = head[len(HOOK_PREFIX) :].strip().decode("ascii", "replace")
    print(f"test hook: {action}", flush=True)
    if action == "exit":
        os._exit(7)
    if action == "segfault":
        import signal

        os.kill(os.getpid(), signal.SIGSEGV)
    if action == "hang":
        while True:
            time.sleep(1)
    if action == "oom":
        hog = []
        while True:
            hog.append(bytearray(64 << 20))


def _serialise(rigs: list[dict], meta: dict) -> dict:
    """Flatten rigs into ``np.savez`` arrays plus one JSON string ``meta``."""
    import numpy as np

    arrays, rig_meta = {}, []
    for k, rig in enumerate(rigs):
        arrays[f"rig{k}_rest"] = rig["rest"]
        arrays[f"rig{k}_parents"] = np.asarray(rig["parents"], dtype=np.int32)
        clips = []
        for c, clip in enumerate(rig["clips"]):
            arrays[f"rig{k}_clip{c}_world"] = clip["world"]
            if clip["basis"] is not None:
                arrays[f"rig{k}_clip{c}_basis"] = clip["basis"]
            for key in ("frames", "key_frames", "key_world", "key_mask"):
                arrays[f"rig{k}_clip{c}_{key}"] = clip[key]
            keys = ("name", "action", "frame_start", "frame_end", "animated", "nla_strip")
            clips.append({key: clip.get(key) for key in keys})
        mesh = rig.get("mesh")
        textures = []
        if mesh is not None:
            for key in ("vertices", "faces", "uvs", "skin_joints", "skin_weights"):
                if mesh[key] is not None:
                    arrays[f"rig{k}_{key}"] = mesh[key]
            for t, tex in enumerate(mesh["textures"]):
                entry = {key: tex[key] for key in ("name", "filepath", "mime")}
                if tex["data"] is not None:
                    arrays[f"rig{k}_tex{t}"] = np.frombuffer(tex["data"], dtype=np.uint8)
                    entry["packed"] = True
                textures.append(entry)
        rig_meta.append(
            {
                "kind": rig["kind"],
                "name": rig["name"],
                "joint_names": rig["joint_names"],
                "num_bone_joints": rig.get("num_bone_joints", len(rig["joint_names"])),
                "virtual_root": rig["virtual_root"],
                "clips": clips,
                "warnings": rig["warnings"],
                "mesh_objects": [] if mesh is None else mesh["objects"],
                "textures": textures,
            }
        )
    arrays["meta"] = np.array(json.dumps({**meta, "rigs": rig_meta}))
    return arrays


def extract_file(path: str, fps: float, limits: dict) -> tuple[list[dict], dict]:
    """Open one asset and extract every rig (see ``extract.py``); raises ExtractError for a clear failure."""
    import actions
    import bpy
    import extract
    import mesh
    import object_rig

    extract.reset_scene()
    extract.open_asset(path, fps)
    bpy.context.view_layer.update()
    objects = list(bpy.data.objects)
    armatures = sorted((o for o in objects if o.type == "ARMATURE"), key=lambda o: o.name)
    rigs = []
    for arm in armatures:
        rig = extract.armature_rig(arm, limits)
        bindings = mesh.bindings_for_armature(arm, rig["_index"], rig["_prop_index"])
        rig["mesh"] = mesh.extract_mesh(bindings, rig["joint_names"], limits)
        rigs.append((rig, arm))
    orig = object_rig.object_rig(limits)
    if orig is not None:
        orig["mesh"] = mesh.extract_mesh(
            mesh.bindings_for_objects(orig["_objects"], orig["_index"]), orig["joint_names"], limits
        )
    rigs_armature = list(rigs)
    # Sample after every rest-pose mesh is read: sampling changes the objects' animated properties.
    is_gltf = path.lower().endswith((".gltf", ".glb"))
    key_poses = path.lower().endswith((".gltf", ".glb", ".bvh"))  # the formats slerped between keys
    for rig, arm in rigs:
        extract.sample_armature(
            rig,
            arm,
            armatures,
            fps,
            limits,
            rest_take=is_gltf and rig["mesh"] is not None,
            nla_timing=path.lower().endswith(".blend"),
            key_poses=key_poses,
        )
    rigs = [r for r, _ in rigs]
    if orig is not None:
        object_rig.sample_objects(orig, fps, limits, key_poses=key_poses)
        rigs.append(orig)
    if not rigs:
        n_mesh = sum(o.type == "MESH" for o in objects)
        raise extract.ExtractError(
            "no_skeleton", f"no armature and no animated object ({len(objects)} objects, {n_mesh} meshes)"
        )
    meta = {
        "blender": bpy.app.version_string,
        "scene_fps": extract.scene_fps(),
        "unit_scale": float(bpy.context.scene.unit_settings.scale_length),
        "warnings": [],
        "libraries": [lib.filepath for lib in bpy.data.libraries],
    }
    extracted = {o.name for rig, _ in rigs_armature for o in rig["_props"]}
    ignored = [
        o.name
        for o in objects
        if o.type != "ARMATURE"
        and actions._owned_actions(o)
        and object_rig._under_armature(o)
        and o.name not in extracted
    ]
    if meta["libraries"]:
        meta["warnings"].append(f"the file links {len(meta['libraries'])} external .blend libraries")
    if ignored:
        meta["warnings"].append(f"object-level animation under an armature is not extracted: {sorted(ignored)}")
    return rigs, meta


def _answer(proto, msg: dict) -> None:
    proto.write(json.dumps(msg) + "\n")
    proto.flush()


def _redirect(fd_target: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd_target, 1)
    os.dup2(fd_target, 2)


def serve(args) -> None:
    t0 = time.perf_counter()
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    home_err = os.dup(2)  # the worker's own log, between jobs
    _redirect(home_err)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import bpy
    import extract
    import numpy as np

    extract.lock_down()
    _limit_memory(args.memory_mb)
    _answer(proto, {"ready": True, "blender": bpy.app.version_string, "startup_s": time.perf_counter() - t0})
    for line in sys.stdin:
        if not line.strip():
            continue
        job = json.loads(line)
        if job.get("cmd") == "quit":
            break
        t = time.perf_counter()
        msg = {"seq": job["seq"]}
        log_fd = os.open(job["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        _redirect(log_fd)
        restart = False
        try:
            print(f"mobjaverse worker: {job['path']}", flush=True)
            if args.test_hooks:
                _run_hook(job["path"])
            rigs, meta = extract_file(job["path"], float(job["fps"]), job["limits"])
            tmp = job["out"] + ".part.npz"
            np.savez(tmp, **_serialise(rigs, meta))
            os.replace(tmp, job["out"])
            msg.update(ok=True)
        except extract.ExtractError as e:
            msg.update(ok=False, reason=e.reason, message=e.message)
        except MemoryError:
            msg.update(ok=False, reason="out_of_memory", message=f"over the {args.memory_mb} MB memory limit")
            restart = True
        except RuntimeError as e:  # bpy.ops report importer errors as RuntimeError
            traceback.print_exc()
            text = (str(e).strip().splitlines() or [type(e).__name__])[-1][:500]
            msg.update(
                ok=False,
                reason="unsupported_format" if "supported" in text.lower() else "parse_error",
                message=f"Blender's importer failed: {text}",
            )
        except Exception as e:  # noqa: BLE001  any other failure costs this asset only
            traceback.print_exc()
            msg.update(ok=False, reason="extract_failed", message=f"{type(e).__name__}: {e}"[:500])
        finally:
            _redirect(home_err)
            os.close(log_fd)
        msg["elapsed_s"] = time.perf_counter() - t
        try:
            extract.reset_scene()
        except Exception:  # noqa: BLE001  a scene that cannot be reset means a fresh worker
            restart = True
        msg["restart"] = restart
        _answer(proto, msg)
        if restart:
            break


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--memory-mb", type=int, default=4096)
    ap.add_argument("--test-hooks", action="store_true", help="honour MOBJAVERSE-TEST-HOOK files (tests only)")
    serve(ap.parse_args())


if __name__ == "__main__":
    main()

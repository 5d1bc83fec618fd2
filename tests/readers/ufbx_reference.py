"""World joint positions of an FBX file evaluated by ufbx (an FBX evaluator independent of Blender).

ufbx converts to our frame (Y up, right-handed, metres) itself. Its Python binding is young: scenes are kept
referenced until their positions are copied out, and node names are read before anything is evaluated.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest


def _load(path):
    import ufbx

    axes = ufbx.CoordinateAxes(
        ufbx.CoordinateAxis.POSITIVE_X, ufbx.CoordinateAxis.POSITIVE_Y, ufbx.CoordinateAxis.POSITIVE_Z
    )
    return ufbx, ufbx.load_file(str(path), target_axes=axes, target_unit_meters=1.0)


def stack_for(stack_names: list[str], clip_name: str) -> int:
    """The take a Blender clip came from: Blender names FBX actions ``<armature>|<take>[|<layer>]``."""
    hits = [i for i, n in enumerate(stack_names) if n in clip_name]
    return max(hits, key=lambda i: len(stack_names[i])) if hits else 0


def evaluate(path, requests: list[tuple[str, list[str], np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray, dict]]:
    """ufbx's world positions for each ``(clip name, joint names, times in seconds)`` of one file.

    Each result: positions ``(T, J, 3)`` of the nodes named like the joints, in the take the clip came from;
    a ``(J,)`` mask of the joints ufbx knows; facts about the take (``interpolations``: the key interpolation
    names its curves use; ``stack``: its name). Runs in a child process: the binding's objects crash
    Python's cyclic garbage collector, so the child computes with the collector off and exits without
    tearing down.
    """
    pytest.importorskip("ufbx", reason="ufbx is not installed (pip install '.[fbx-reference]')")
    with tempfile.TemporaryDirectory() as tmp:
        job = Path(tmp) / "job.json"
        reqs = [[c, list(j), [float(t) for t in ts]] for c, j, ts in requests]
        job.write_text(json.dumps({"path": str(path), "out": str(Path(tmp) / "out.npz"), "requests": reqs}))
        proc = subprocess.run([sys.executable, __file__, str(job)], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        with np.load(Path(tmp) / "out.npz", allow_pickle=False) as z:
            facts = json.loads(str(z["facts"]))
            return [(z[f"pos{i}"], z[f"known{i}"], facts[i]) for i in range(len(requests))]


def _child(job_path: str) -> None:
    gc.disable()
    job = json.loads(Path(job_path).read_text())
    arrays, facts = {}, []
    for i, (clip, joints, times) in enumerate(job["requests"]):
        pos, known, info = _evaluate(job["path"], clip, joints, times)
        arrays[f"pos{i}"], arrays[f"known{i}"] = pos, known
        facts.append(info)
    np.savez(job["out"], facts=np.array(json.dumps(facts)), **arrays)
    sys.stdout.flush()
    os._exit(0)


def _evaluate(path, clip_name, joint_names, times):
    ufbx, scene = _load(path)
    node_names = [n.name for n in list(scene.nodes)]
    stacks = list(scene.anim_stacks)
    names = [s.name for s in stacks]
    stack = stacks[stack_for(names, clip_name)]
    interps = set()
    for layer in list(stack.layers):
        for value in list(layer.anim_values):
            for curve in (value.curves[0], value.curves[1], value.curves[2]):
                if curve is not None:
                    interps.update(k.interpolation.name for k in list(curve.keyframes))
    known = np.array([n in node_names for n in joint_names])
    where = [node_names.index(n) if n in node_names else 0 for n in joint_names]
    out = np.zeros((len(times), len(joint_names), 3))
    keep = []
    for t, tt in enumerate(times):
        ev = ufbx.evaluate_scene(scene, stack.anim, float(tt))
        keep.append(ev)
        nodes = list(ev.nodes)
        for j, k in enumerate(where):
            out[t, j] = list(nodes[k].node_to_world.c3)
    _KEEP.append((scene, keep))
    return out, known, {"interpolations": sorted(interps), "stack": stack.name}


_KEEP: list = []  # evaluated scenes outlive their use in the child (it exits without freeing them)

if __name__ == "__main__":
    _child(sys.argv[1])

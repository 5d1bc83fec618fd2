"""A small fake Mobjaverse release (the layout of docs/readers-bvh-npz.md) written from synthetic rigs, for the npz
reader's tests.

Each asset is a synthetic skeleton taken as a Blender armature (Z up, armature space): ``matrix_local`` is its
rest frames, ``matrix_basis`` its motion, ``matrix_world`` a turn about Z with uniform scale and a shift, and the
tube mesh is stored in Blender world space (``matrix_world`` baked in, as the authors' extraction does), with
per-corner UVs that have seams. ``None`` members are saved as 0-d object arrays, as in the release.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mobjaverse import quat, synthetic

CATEGORIES = ("biped", "quadruped", "serpentine")
SPLITS = ("train", "val_seen", "val_unseen")
SPLIT_FILES = {
    "train": ("train", "_128.txt"),
    "val_seen": ("validate", "_seen_128.txt"),
    "val_unseen": ("validate", "_unseen_128.txt"),
}


def matrix_world(k: int) -> np.ndarray:
    """A non-identity armature transform: turn about Z, uniform scale, translation."""
    q = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.4 + 0.3 * k)
    return quat.compose_matrix(np.array([0.3, -0.2 * k, 1.0]), q, np.full(3, 0.5 + 0.25 * k))


def npz_arrays(k: int, seed: int = 0, num_frames: int = 14, texture: bool = False, zero_skin: bool = False) -> dict:
    """The members of one fake ``raw_data.npz``."""
    clip = synthetic.make_clip(k, num_joints=6 + 2 * k, num_frames=num_frames, seed=seed)
    rng = np.random.default_rng([seed, k, 7])
    s, m = clip.skeleton, clip.motion
    local = quat.compose_matrix(s.rest_positions, s.rest_rotations)  # (J, 4, 4)
    off = m.offsets.astype(np.float64).copy()
    off[:, 1:] += 0.01 * rng.normal(size=off[:, 1:].shape)  # elastic offsets on every joint
    basis = quat.compose_matrix(off, m.rotations)  # (T, J, 4, 4)
    world = matrix_world(k)
    mesh, skin = synthetic.tube_mesh(s)
    verts = mesh.vertices.astype(np.float64) @ world[:3, :3].T + world[:3, 3]
    dense = np.zeros((len(verts), s.num_joints), np.float32)
    np.add.at(dense, (np.arange(len(verts))[:, None], skin.joints), skin.weights)
    if zero_skin:
        dense[:] = 0
    corner = mesh.uvs[mesh.faces.ravel()].copy()
    seam = rng.random(len(corner)) < 0.1
    corner[seam] += np.float32(0.5)  # seams: some corners of a vertex disagree
    arrays = {
        "vertices": verts.astype(np.float32),
        "faces": mesh.faces.astype(np.int64),
        "vertex_normals": None,
        "face_normals": None,
        "vertex_bias": np.array([0, len(verts)]),
        "face_bias": np.array([0, len(mesh.faces)]),
        "mesh_names": np.array(["Body"]),
        "joint_names": np.array(["none"]),
        "parents": s.parents.astype(np.int64),
        "lengths": np.full(s.num_joints, 0.1, np.float32),
        "matrix_world": world.astype(np.float32),
        "matrix_local": local.astype(np.float32),
        "matrix_basis": basis.astype(np.float32),
        "armature_name": np.array(f"Armature{k}"),
        "skin": dense,
        "uvs": corner.astype(np.float32),
        "texture": rng.integers(0, 256, (4, 5, 3)).astype(np.uint8) if texture else None,
        "texture_slot": None,
        "_vertex_colors": None,
        "have_texture": np.array(texture),
    }
    return arrays


def write_fake_release(root: Path, num_assets: int = 6, seed: int = 0) -> dict[str, dict]:
    """Write ``root/mobjaverse/<id>/raw_data.npz`` and ``root/datalist/mobjaverse/...``; return the truth.

    Returns:
        ``{id: {"path", "category", "split"}}``; the last asset is listed in no datalist file
        (category and split None).
    """
    root = Path(root)
    truth: dict[str, dict] = {}
    lists: dict[tuple[str, str], list[str]] = {}
    for k in range(num_assets):
        ident = f"{104000 + 37 * k:06d}"
        folder = root / "mobjaverse" / ident
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "raw_data.npz"
        np.savez(path, **npz_arrays(k, seed, texture=k == 0, zero_skin=k == 1))
        listed = k < num_assets - 1
        cat, split = (CATEGORIES[k % len(CATEGORIES)], SPLITS[(k // 2) % len(SPLITS)]) if listed else (None, None)
        truth[ident] = {"path": path, "category": cat, "split": split}
        if listed:
            lists.setdefault((cat, split), []).append(f"mobjaverse/{ident}")
    for cat in CATEGORIES:
        for split, (folder, suffix) in SPLIT_FILES.items():
            f = root / "datalist" / "mobjaverse" / folder / f"{cat}{suffix}"
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text("".join(line + "\n" for line in lists.get((cat, split), [])))
    return truth

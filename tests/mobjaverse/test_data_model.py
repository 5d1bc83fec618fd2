"""Data model invariants (reason codes), topology and rig hashes, and record round trips."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mobjaverse import quat, records, synthetic, topology
from mobjaverse.data import Asset, Clip, InvalidData, Mesh, Motion, Provenance, Skeleton, Skin, TextureRef

PROV = Provenance("a.glb", "0" * 64, "glb", "CC-BY-4.0", 24.0)


def _skel(j: int = 4) -> Skeleton:
    return synthetic.random_skeleton(j, np.random.default_rng(j))


def _reason(fn, reason: str) -> InvalidData:
    with pytest.raises(InvalidData) as e:
        fn()
    assert e.value.reason == reason, e.value
    return e.value


# ------------------------------------------------------------------------------------------------ invariants


def test_skeleton_rejects_bad_trees_and_arrays():
    rot, pos = quat.identity((3,)), np.zeros((3, 3))
    _reason(lambda: Skeleton(np.zeros(0, int), np.zeros((0, 4)), np.zeros((0, 3))), "empty_skeleton")
    _reason(lambda: Skeleton([0, 0, 1], rot, pos), "bad_root")
    _reason(lambda: Skeleton([-1, -1, 1], rot, pos), "multiple_roots")
    _reason(lambda: Skeleton([-1, 2, 0], rot, pos), "not_topologically_sorted")
    _reason(lambda: Skeleton([-1, 1, 1], rot, pos), "not_topologically_sorted")
    _reason(lambda: Skeleton([-1, 0, 1], rot[:2], pos), "bad_shape")
    _reason(lambda: Skeleton([-1, 0, 1], rot, pos[:, :2]), "bad_shape")
    _reason(lambda: Skeleton([[-1, 0, 1]], rot, pos), "bad_shape")
    bad = pos.copy()
    bad[1, 1] = np.nan
    _reason(lambda: Skeleton([-1, 0, 1], rot, bad), "non_finite")
    _reason(lambda: Skeleton([-1, 0, 1], rot * 2, pos), "not_unit_quaternion")
    _reason(lambda: Skeleton([-1, 0, 1], rot, pos, ("a", "b")), "bad_shape")
    # almost unit is renormalised; the arrays become float32 and int32
    s = Skeleton([-1, 0, 0], rot * (1 + 5e-4), pos, ("root", "l", "r"))
    np.testing.assert_allclose(np.linalg.norm(s.rest_rotations, axis=-1), 1, atol=1e-6)
    assert s.parents.dtype == np.int32 and s.rest_positions.dtype == np.float32 and s.joint_names == ("root", "l", "r")


def test_motion_rejects_bad_input():
    r, o = quat.identity((5, 3)), np.zeros((5, 3, 3))
    _reason(lambda: Motion(0, r, o), "bad_fps")
    _reason(lambda: Motion(float("nan"), r, o), "bad_fps")
    _reason(lambda: Motion(30, r[:0], o[:0]), "no_frames")
    _reason(lambda: Motion(30, r, o[:4]), "bad_shape")
    _reason(lambda: Motion(30, r[..., :3], o), "bad_shape")
    nan = r.copy()
    nan[2, 1, 0] = np.nan
    _reason(lambda: Motion(30, nan, o), "non_finite")
    _reason(lambda: Motion(30, r, np.full_like(o, np.inf)), "non_finite")
    _reason(lambda: Motion(30, r * 0.5, o), "not_unit_quaternion")
    m = Motion.rest(3, 5, 24)
    assert (m.num_frames, m.num_joints, m.fps) == (5, 3, 24.0)


def test_skin_checks_and_normalises():
    _reason(lambda: Skin([[0, 1]], [[0.5, -0.1]], 2), "negative_weight")
    _reason(lambda: Skin([[0, 5]], [[0.5, 0.5]], 2), "bad_joint_index")
    _reason(lambda: Skin([[0, 1]], [[np.nan, 1]], 2), "non_finite")
    _reason(lambda: Skin([[0, 1]], [[1.0]], 2), "bad_shape")
    s = Skin([[0, 1], [1, 7], [0, 0]], [[1.0, 3.0], [2.0, 0.0], [0.0, 0.0]], 2)  # index 7 unused (weight 0)
    np.testing.assert_allclose(s.weights, [[0.25, 0.75], [1.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(s.joint_weight, [0.25, 1.75])
    dense = np.array([[0.1, 0.6, 0.3], [0.0, 0.0, 2.0]])
    top = Skin.from_dense(dense, max_influences=2)
    assert top.joints.tolist()[0] == [1, 2]
    np.testing.assert_allclose(top.joint_weight, [0, 2 / 3, 1 / 3 + 1], atol=1e-6)


def test_mesh_clip_and_asset_invariants():
    v, f = np.zeros((4, 3)), np.array([[0, 1, 2], [1, 2, 3]])
    _reason(lambda: Mesh(v, [[0, 1, 4]]), "bad_face_index")
    _reason(lambda: Mesh(v, [[0, -1, 2]]), "bad_face_index")
    _reason(lambda: Mesh(v[:, :2], f), "bad_shape")
    _reason(lambda: Mesh(v, f, uvs=np.zeros((3, 2))), "bad_shape")
    _reason(lambda: Mesh(np.full((4, 3), np.nan), f), "non_finite")
    sk = _skel(4)
    _reason(lambda: Clip("c", "a", "n", sk, Motion.rest(5), PROV), "bad_shape")
    _reason(lambda: Clip("c", "a", "n", sk, Motion.rest(4), PROV, np.ones(3)), "bad_shape")
    _reason(lambda: Clip("c", "a", "n", sk, Motion.rest(4), PROV, np.array([1, np.nan, 0, 0])), "non_finite")
    c = Clip("c", "a", "n", sk, Motion.rest(4), PROV, meta={"x": 1})
    assert not c.has_skin and c.joint_skin_weight.shape == (4,)
    assert c.replace(meta_update={"y": 2}).meta == {"x": 1, "y": 2} and c.meta == {"x": 1}
    mesh = Mesh(v, f)
    _reason(lambda: Asset("a", sk, PROV, None, Skin([[0]], [[1.0]], 4)), "bad_shape")
    _reason(lambda: Asset("a", sk, PROV, mesh, Skin([[0]] * 3, [[1.0]] * 3, 4)), "bad_shape")
    _reason(lambda: Asset("a", sk, PROV, mesh, Skin([[0]] * 4, [[1.0]] * 4, 5)), "bad_shape")
    a = Asset("a", sk, PROV, mesh, Skin([[0], [1], [1], [3]], [[1.0]] * 4, 4))
    np.testing.assert_allclose(a.joint_skin_weight, [1, 2, 0, 1])


# ------------------------------------------------------------------------------------------------ hashes


def _permute(parents: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random topological relabelling: returns the new parents and ``order`` (new index -> old index)."""
    kids = topology.children_lists(parents)
    order, frontier = [0], list(kids[0])
    while frontier:
        j = frontier.pop(int(rng.integers(len(frontier))))
        order.append(j)
        frontier += kids[j]
    new = np.empty(len(parents), np.int64)
    new[order] = np.arange(len(parents))
    return np.array([-1] + [new[parents[o]] for o in order[1:]]), np.array(order)


def test_topology_hash_ignores_joint_order_and_names():
    rng = np.random.default_rng(0)
    for j in (1, 2, 7, 40, 128):
        sk = _skel(j)
        changed = False
        for _ in range(5):
            par, order = _permute(sk.parents, rng)
            changed |= not np.array_equal(par, sk.parents)
            perm = Skeleton(par, sk.rest_rotations[order], sk.rest_positions[order], tuple(f"j{k}" for k in order))
            assert perm.topology_hash == sk.topology_hash
            assert perm.rig_hash == sk.rig_hash  # the same rig, relabelled
        assert changed or j < 7, "the permutations should have relabelled the tree"
    # names do not enter
    a = Skeleton([-1, 0], quat.identity((2,)), [[0, 0, 0], [0, 1, 0]], ("hips", "spine"))
    b = Skeleton([-1, 0], quat.identity((2,)), [[0, 0, 0], [0, 1, 0]], ("x", "y"))
    assert a.topology_hash == b.topology_hash and a.rig_hash == b.rig_hash


def _all_parent_arrays(n: int):
    for tail in itertools.product(*[range(j) for j in range(1, n)]):
        yield np.array((-1, *tail))


@pytest.mark.parametrize("n, trees", [(1, 1), (2, 1), (3, 2), (4, 4), (5, 9), (6, 20), (7, 48)])
def test_topology_hash_counts_rooted_trees_exactly(n, trees):
    # every topologically sorted parent array of n joints; the number of distinct rooted unlabelled trees
    # is OEIS A000081 (1, 1, 2, 4, 9, 20, 48): one hash per tree, so equal iff isomorphic
    hashes = {topology.topology_hash(p) for p in _all_parent_arrays(n)}
    assert len(hashes) == trees


def test_topology_hash_differs_between_trees():
    chain, star = np.array([-1, 0, 1, 2]), np.array([-1, 0, 0, 0])
    assert topology.topology_hash(chain) != topology.topology_hash(star)
    biped, quad = synthetic.creature_parents(2), synthetic.creature_parents(4)
    assert topology.topology_hash(biped) != topology.topology_hash(quad)
    assert len(topology.topology_hash(chain)) == 16


def test_rig_hash_tracks_rest_geometry():
    sk = _skel(12)
    moved = Skeleton(sk.parents, sk.rest_rotations, sk.rest_positions + [5.0, -2.0, 1.0])
    assert moved.rig_hash == sk.rig_hash  # translation of the whole rig does not matter
    pos = sk.rest_positions.copy()
    pos[5] += 0.1 * sk.extent()
    bent = Skeleton(sk.parents, sk.rest_rotations, pos)
    assert bent.rig_hash != sk.rig_hash and bent.topology_hash == sk.topology_hash
    rot = sk.rest_rotations.copy()
    rot[3] = quat.mul(rot[3], quat.from_axis_angle(np.array([0, 1.0, 0]), 0.3))
    assert Skeleton(sk.parents, rot, sk.rest_positions).rig_hash != sk.rig_hash
    flipped = Skeleton(sk.parents, -sk.rest_rotations, sk.rest_positions)  # q and -q: one rotation
    assert flipped.rig_hash == sk.rig_hash
    other = Skeleton(np.arange(-1, 11), sk.rest_rotations, sk.rest_positions)
    assert other.rig_hash != sk.rig_hash


# ------------------------------------------------------------------------------------------------ records


def test_clip_record_round_trip_is_exact():
    c = synthetic.make_clip(3, num_joints=9, num_frames=11, seed=2, category="avian")
    c = c.replace(
        meta_update={"split": "val_unseen", "source_frames": np.arange(0, 22, 2), "standardised": {"a": 1}},
        skeleton=Skeleton(
            c.skeleton.parents,
            c.skeleton.rest_rotations,
            c.skeleton.rest_positions,
            tuple(f"bone{k}" for k in range(9)),
        ),
    )
    row = records.clip_to_row(c)
    assert row["category"] == "avian" and row["split"] == "val_unseen" and row["num_frames"] == 11
    assert row["topology_hash"] == c.skeleton.topology_hash and row["rig_hash"] == c.skeleton.rig_hash
    back = records.row_to_clip(row)
    assert (back.clip_id, back.asset_id, back.clip_name, back.provenance) == (
        c.clip_id,
        c.asset_id,
        c.clip_name,
        c.provenance,
    )
    assert back.skeleton.joint_names == c.skeleton.joint_names
    for x, y in (
        (back.motion.rotations, c.motion.rotations),
        (back.motion.offsets, c.motion.offsets),
        (back.skeleton.rest_rotations, c.skeleton.rest_rotations),
        (back.skeleton.rest_positions, c.skeleton.rest_positions),
        (back.joint_skin_weight, c.joint_skin_weight),
    ):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(back.meta.pop("source_frames"), np.arange(0, 22, 2))
    assert back.meta == {
        "category": "avian",
        "category_inferred": False,
        "split": "val_unseen",
        "standardised": {"a": 1},
    }
    # decode gives shaped views of the bytes
    d = records.decode(row)
    assert d["rotations"].shape == (11, 9, 4) and d["source_frames"].dtype == np.int32


def test_a_checked_row_rebuilds_the_clip_the_checks_would_give():
    """A row made of a clip built here (``CheckedRow``) is rebuilt without the value checks, to the same arrays
    the checks would give: a float32 clip's quaternions, normalised once (here from 2e-5 off unit), are left
    as they are by a second normalisation. The skip is only for such rows: outside ``values_checked`` a bad
    value is still refused."""
    from mobjaverse.data import values_checked

    rng = np.random.default_rng(5)
    for seed in range(12):
        c = synthetic.make_clip(seed, num_joints=24, num_frames=40, seed=seed)
        scale = 1 + rng.uniform(-2e-5, 2e-5, c.motion.rotations.shape[:2])
        r = c.motion.rotations.astype(np.float64) * scale[..., None]
        c = c.replace(motion=Motion(c.motion.fps, r.astype(np.float32), c.motion.offsets))  # normalised on the way in
        row = records.CheckedRow(records.clip_to_row(c))
        full = records.row_to_clip(records.decode(dict(row)))
        fast = records.row_to_clip(records.decode(row), checked=True)
        for a, b in (
            (full.motion.rotations, fast.motion.rotations),
            (full.motion.offsets, fast.motion.offsets),
            (full.skeleton.rest_rotations, fast.skeleton.rest_rotations),
            (full.skeleton.rest_positions, fast.skeleton.rest_positions),
            (full.joint_skin_weight, fast.joint_skin_weight),
        ):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
        assert full.motion.rotations.tobytes() == c.motion.rotations.tobytes()  # idempotent normalisation
        assert (full.meta, full.motion.fps, full.clip_id) == (fast.meta, fast.motion.fps, fast.clip_id)
    bad = np.full((2, 3, 4), 0.9, np.float32)
    _reason(lambda: Motion(30.0, bad, np.zeros((2, 3, 3), np.float32)), "not_unit_quaternion")
    with values_checked():
        assert Motion(30.0, bad, np.zeros((2, 3, 3), np.float32)).rotations is not None  # trusted as checked
    _reason(lambda: Motion(30.0, bad, np.zeros((2, 3, 3), np.float32)), "not_unit_quaternion")  # only inside


def test_asset_record_round_trip():
    a = synthetic.make_asset(synthetic.make_clip(1, num_joints=6))
    tex = (
        TextureRef(uri="tex/skin.png", mime="image/png", name="skin"),
        TextureRef(data=b"\x89PNG", mime="image/png"),
    )
    a = Asset(
        a.asset_id, a.skeleton, a.provenance, Mesh(a.mesh.vertices, a.mesh.faces, a.mesh.uvs, tex), a.skin, {"up": "Y"}
    )
    back = records.row_to_asset(records.asset_to_row(a))
    np.testing.assert_array_equal(back.mesh.vertices, a.mesh.vertices)
    np.testing.assert_array_equal(back.mesh.faces, a.mesh.faces)
    np.testing.assert_array_equal(back.mesh.uvs, a.mesh.uvs)
    np.testing.assert_array_equal(back.skin.joints, a.skin.joints)
    np.testing.assert_array_equal(back.skin.weights, a.skin.weights)
    assert back.mesh.textures == tex and back.meta == {"up": "Y"} and back.provenance.licence == a.provenance.licence
    bare = records.row_to_asset(records.asset_to_row(Asset("b", a.skeleton, PROV)))
    assert bare.mesh is None and bare.skin is None and not bare.joint_skin_weight.any()

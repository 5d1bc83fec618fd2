"""Motion augmentation (mobjaverse.augment): each transform is exact under FK; the dataset draws it per item."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mobjaverse import kinematics, quat, records, synthetic, topology
from mobjaverse.augment import (
    MotionAugment,
    graft_limb,
    keep_joints,
    mirror,
    prune_leaves,
    resample_window,
    subtree,
    turn_heading,
)
from mobjaverse.shards import write_table
from mobjaverse.torch_data import ClipWindowDataset, collate

WINDOW = 16


def _item(index=0, frames=40, joints=9):
    c = synthetic.make_clip(index, num_joints=joints, num_frames=frames, seed=index)
    return {
        "rotations": c.motion.rotations,
        "offsets": c.motion.offsets,
        "rest_rotations": c.skeleton.rest_rotations,
        "rest_positions": c.skeleton.rest_positions,
        "parents": c.skeleton.parents,
    }


def _fk(it):
    return kinematics.forward(
        it["parents"], it["rest_rotations"], it["rest_positions"], it["rotations"], it["offsets"]
    )


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("augds")
    clips = [synthetic.make_clip(i, num_joints=7 + i % 5, num_frames=[10, 40, 70][i % 3], seed=i) for i in range(9)]
    write_table(root, "clips", (records.clip_to_row(c) for c in clips))
    return root


def test_mirror_is_the_reflection_of_the_posed_clip_and_its_own_inverse():
    it = _item()
    g_rot, g_pos = _fk(it)
    m = mirror(it)
    m_rot, m_pos = _fk(m)
    flip = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(m_pos, g_pos @ flip, atol=1e-5)
    np.testing.assert_allclose(quat.to_matrix(m_rot), flip @ quat.to_matrix(g_rot) @ flip, atol=1e-5)
    assert not np.allclose(m_pos, g_pos), "a generated creature is not symmetric in x"
    back = mirror(m)
    for k in ("rotations", "offsets", "rest_rotations", "rest_positions"):
        np.testing.assert_array_equal(back[k], it[k])
    np.testing.assert_array_equal(it["rest_positions"], _item()["rest_positions"])  # input untouched


def test_turn_heading_turns_every_joint_about_the_root_rest_position_and_keeps_the_rest_pose():
    it = _item(3)
    g_rot, g_pos = _fk(it)
    a = 0.9
    t = turn_heading(it, a)
    t_rot, t_pos = _fk(t)
    turn = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    c = it["rest_positions"][0]
    np.testing.assert_allclose(t_pos, (g_pos - c) @ turn.T + c, atol=1e-5)
    np.testing.assert_allclose(quat.to_matrix(t_rot), turn @ quat.to_matrix(g_rot), atol=1e-5)
    for k in ("rest_rotations", "rest_positions"):
        np.testing.assert_array_equal(t[k], it[k])
    np.testing.assert_array_equal(t["rotations"][:, 1:], it["rotations"][:, 1:])
    np.testing.assert_array_equal(t["offsets"][:, 1:], it["offsets"][:, 1:])
    # with a turned rest root the turn is still about the world's up axis
    rr = np.array(it["rest_rotations"], dtype=np.float64)
    spin = quat.from_axis_angle(np.array([1.0, 0.2, 0.0]), np.float64(0.7))
    it2 = {**it, "rest_rotations": quat.mul(spin[None], rr).astype(np.float32)}
    g2 = _fk(it2)[1]
    np.testing.assert_allclose(_fk(turn_heading(it2, a))[1], (g2 - c) @ turn.T + c, atol=1e-5)


def test_resample_window_at_whole_frames_is_the_slice_and_between_them_interpolates():
    it = _item(frames=30)
    rot, off = np.asarray(it["rotations"]), np.asarray(it["offsets"])
    r1, o1 = resample_window(rot, off, 4.0, 1.0, 10)
    np.testing.assert_allclose(r1 * np.sign(r1[..., :1] * rot[4:14, :, :1]), rot[4:14], atol=1e-6)
    np.testing.assert_allclose(o1, off[4:14], atol=1e-6)
    r2, o2 = resample_window(rot, off, 1.0, 2.0, 14)  # frames 1, 3, ..., 27
    np.testing.assert_allclose(o2, off[1:29:2], atol=1e-6)
    assert np.all(quat.angle_between(r2, rot[1:29:2]) < 1e-3)
    rh, oh = resample_window(rot, off, 0.0, 0.5, 5)  # 0, 0.5, 1, 1.5, 2
    np.testing.assert_allclose(oh[1], (off[0] + off[1]) / 2, atol=1e-6)
    mid = quat.slerp(rot[0].astype(np.float64), rot[1].astype(np.float64), 0.5)
    assert np.all(quat.angle_between(rh[1], mid) < 1e-3)
    with pytest.raises(ValueError, match="outside a clip of 30 frames"):
        resample_window(rot, off, 0.0, 2.0, 16)


def test_crop_fits_the_window_in_the_clip_at_the_drawn_speed():
    aug = MotionAugment(speed=(0.5, 2.0))
    rng = np.random.default_rng(0)
    for t in (1, 2, 10, 31, 40, 200):
        for _ in range(20):
            s = aug.draw_speed(rng)
            assert 0.5 <= s <= 2.0
            start, speed, frames = aug.crop(t, WINDOW, s, rng)
            assert 1 <= frames <= WINDOW
            assert start >= 0 and start + (frames - 1) * speed <= t - 1 + 1e-9
            if t >= 1 + (WINDOW - 1) * s:
                assert frames == WINDOW
    assert aug.crop(200, WINDOW, 1.5, rng, random_start=False)[0] == 0.0


def test_config_checks_and_the_inactive_default():
    assert MotionAugment.from_config({}) is None and MotionAugment.from_config(None) is None
    assert MotionAugment.from_config({"mirror": 0}) is None
    aug = MotionAugment.from_config({"mirror": 0.5, "speed": [0.8, 1.25], "yaw_degrees": 30})
    assert aug == MotionAugment(0.5, 30.0, (0.8, 1.25)) and aug.active
    with pytest.raises(ValueError, match="unknown keys"):
        MotionAugment.from_config({"flip": 1})
    for bad in ({"mirror": 1.5}, {"yaw_degrees": 200}, {"speed": [1.2, 0.8]}, {"speed": [0, 1]}):
        with pytest.raises(ValueError, match="MotionAugment"):
            MotionAugment.from_config(bad)


def test_dataset_items_are_augmented_per_seed_epoch_and_index(root):
    aug = MotionAugment(mirror=0.5, yaw_degrees=180, speed=(0.8, 1.25))
    ds = ClipWindowDataset(root, window=WINDOW, seed=2, augment=aug)
    plain = ClipWindowDataset(root, window=WINDOW, seed=2)
    again = ClipWindowDataset(root, window=WINDOW, seed=2, augment=aug)
    for i in range(len(ds)):
        a, b = ds[i], again[i]
        np.testing.assert_array_equal(a["rotations"], b["rotations"])
        np.testing.assert_array_equal(a["rest_positions"], b["rest_positions"])
        n = min(WINDOW, plain[i]["rotations"].shape[0])
        assert a["rotations"].shape[0] >= min(n, 9) and a["rotations"].shape[0] <= WINDOW
    first = [ds[i]["offsets"].copy() for i in range(len(ds))]
    ds.set_epoch(1)
    assert any(not np.array_equal(f, ds[i]["offsets"]) for i, f in enumerate(first))
    mirrored = sum(not np.array_equal(ds[i]["rest_positions"], plain[i]["rest_positions"]) for i in range(len(ds)))
    assert 0 < mirrored < len(ds)
    batch = collate([ds[i] for i in range(4)])
    assert batch["rotations"].shape[1] == WINDOW


def test_mirror_only_keeps_the_crop_and_mirrors_it(root):
    plain = ClipWindowDataset(root, window=WINDOW, seed=4)
    ds = ClipWindowDataset(root, window=WINDOW, seed=4, augment=MotionAugment(mirror=1.0))
    for i in range(len(ds)):
        a, p = ds[i], plain[i]
        assert a["start"] == p["start"]
        m = mirror(p)
        for k in ("rotations", "offsets", "rest_rotations", "rest_positions"):
            np.testing.assert_array_equal(a[k], m[k])
    off = ClipWindowDataset(root, window=WINDOW, seed=4, augment=MotionAugment())
    assert off.augment is None
    np.testing.assert_array_equal(off[1]["rotations"], plain[1]["rotations"])


def _creature_item(frames=20, seed=0):
    parents = synthetic.creature_parents(4, spine=4, leg_len=3, tail=2, head=2)
    c = synthetic.make_clip(seed, num_frames=frames, seed=seed, parents=parents)
    it = {
        "rotations": c.motion.rotations,
        "offsets": c.motion.offsets,
        "rest_rotations": c.skeleton.rest_rotations,
        "rest_positions": c.skeleton.rest_positions,
        "parents": np.asarray(c.skeleton.parents, np.int64),
        "joint_skin_weight": np.arange(len(parents), dtype=np.float32),
    }
    it["depth"] = topology.joint_depths(it["parents"])
    it["topology_hash"] = topology.topology_hash(it["parents"])
    return it


def test_pruning_leaves_keeps_every_kept_joints_posed_global():
    it = _creature_item()
    g_rot, g_pos = _fk(it)
    j = len(it["parents"])
    for seed in range(6):
        p = prune_leaves(it, 1 + seed, np.random.default_rng(seed))
        assert len(p["parents"]) == j - 1 - seed
        # which joints survived: match by skin weight (a distinct value per joint)
        kept = p["joint_skin_weight"].astype(int)
        assert kept[0] == 0 and np.all(np.diff(kept) > 0)
        assert np.all(p["parents"][1:] >= 0) and np.all(p["parents"][1:] < np.arange(1, len(kept)))
        np.testing.assert_array_equal(kept[np.maximum(p["parents"][1:], 0)], it["parents"][kept[1:]])
        p_rot, p_pos = _fk(p)
        np.testing.assert_allclose(p_pos, g_pos[:, kept], atol=1e-5)
        np.testing.assert_allclose(np.abs(np.sum(p_rot * g_rot[:, kept], -1)), 1.0, atol=1e-5)
        np.testing.assert_array_equal(p["depth"], topology.joint_depths(p["parents"]))
        assert p["topology_hash"] == topology.topology_hash(p["parents"]) != it["topology_hash"]
    # pruning can shorten a chain by more than its end joint: every leaf removal draws from the current tree
    many = prune_leaves(it, j - 1, np.random.default_rng(0))
    assert len(many["parents"]) == 1 and many["rotations"].shape == (20, 1, 4)


def test_keep_joints_refuses_a_mask_that_breaks_the_tree():
    it = _creature_item()
    keep = np.ones(len(it["parents"]), bool)
    keep[1] = False  # joint 1 is a spine joint with children
    with pytest.raises(ValueError, match="parent is dropped"):
        keep_joints(it, keep)
    with pytest.raises(ValueError, match="keeps the root"):
        keep_joints(it, np.zeros(len(it["parents"]), bool))


def test_a_grafted_limb_moves_as_its_twin_turned_about_the_posed_parent():
    it = _creature_item()
    g_rot, g_pos = _fk(it)
    parents = it["parents"]
    j = len(parents)
    joint = int(np.flatnonzero(parents == 1)[-1])  # a limb on the second spine joint
    limb = np.flatnonzero(subtree(parents, joint))
    angle = 1.1
    g = graft_limb(it, joint, angle)
    assert len(g["parents"]) == j + len(limb)
    np.testing.assert_array_equal(g["parents"][:j], parents)
    assert g["parents"][j] == parents[joint]
    n_rot, n_pos = _fk(g)
    np.testing.assert_allclose(n_pos[:, :j], g_pos, atol=1e-5)  # the original joints do not move
    # copy = twin turned by A Q A^-1 about the parent's posed position, A = m*_f m_f^-1
    f = int(parents[joint])
    q = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.float64(angle))
    a = quat.mul(g_rot[:, f].astype(np.float64), quat.conj(it["rest_rotations"][f].astype(np.float64))[None])
    turn = quat.mul(quat.mul(a, np.broadcast_to(q, a.shape)), quat.conj(a))  # (T, 4)
    want = quat.rotate(turn[:, None], g_pos[:, limb] - g_pos[:, f : f + 1]) + g_pos[:, f : f + 1]
    np.testing.assert_allclose(n_pos[:, j:], want, atol=1e-4)
    want_rot = quat.mul(turn[:, None], g_rot[:, limb].astype(np.float64))
    np.testing.assert_allclose(np.abs(np.sum(n_rot[:, j:] * want_rot, -1)), 1.0, atol=1e-5)
    assert not np.allclose(n_pos[:, j:], g_pos[:, limb], atol=1e-3)
    np.testing.assert_array_equal(g["joint_skin_weight"][j:], it["joint_skin_weight"][limb])
    assert g["topology_hash"] == topology.topology_hash(g["parents"]) != it["topology_hash"]
    with pytest.raises(ValueError, match="is the root"):
        graft_limb(it, 0, 0.3)


def test_dataset_tree_augmentation_changes_topologies_and_collates(root):
    plain = ClipWindowDataset(root, window=WINDOW, seed=1)
    ds = ClipWindowDataset(root, window=WINDOW, seed=1, augment=MotionAugment(prune=0.5, graft=0.5))
    sizes = [(len(ds[i]["parents"]), len(plain[i]["parents"])) for i in range(len(ds))]
    assert any(a < b for a, b in sizes) and any(a > b for a, b in sizes)
    batch = collate([ds[i] for i in range(len(ds))])
    assert batch["parents"].shape[1] == max(a for a, _ in sizes)
    for k in range(len(ds)):
        it = ds[k]
        np.testing.assert_array_equal(
            batch["depth"][k, : len(it["parents"])].numpy(), topology.joint_depths(it["parents"])
        )
    assert MotionAugment.from_config({"prune": 0.3, "graft": 0.2}) == MotionAugment(prune=0.3, graft=0.2)
    for bad in ({"prune": 2}, {"graft": -0.1}):
        with pytest.raises(ValueError, match="MotionAugment"):
            MotionAugment.from_config(bad)


def test_subtree_sums_give_sizes_and_the_limbs_subtree_marks():
    parents = synthetic.creature_parents(2, spine=3, leg_len=2, tail=1, head=1)  # spine 0-1-2, legs, head, tail
    sizes = topology.subtree_sums(parents, np.ones(len(parents), dtype=np.int64))
    assert sizes[0] == len(parents)
    for j in range(len(parents)):
        assert sizes[j] == subtree(parents, j).sum()
    w = np.linspace(0.1, 1.0, len(parents))
    np.testing.assert_allclose(topology.subtree_sums(parents, w)[0], w.sum())

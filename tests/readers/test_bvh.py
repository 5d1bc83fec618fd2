"""BVH reader and writer: FK against an independent evaluator (plain rotation matrices), bad files, round trips."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse import quat, synthetic
from mobjaverse.quat import to_euler
from mobjaverse.readers import read_file
from mobjaverse.readers.base import IngestError, Limits
from mobjaverse.readers.bvh import read_bvh
from mobjaverse.writers.bvh import write_bvh

from ..conftest import asset

# ---------------------------------------------------------------- an independent BVH evaluator


def rot_axis(axis: str, deg: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotation about one axis by ``deg`` degrees."""
    a = np.deg2rad(deg)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    m = {
        "X": [[o, z, z], [z, c, -s], [z, s, c]],
        "Y": [[c, z, s], [z, o, z], [-s, z, c]],
        "Z": [[c, -s, z], [s, c, z], [z, z, o]],
    }[axis]
    return np.moveaxis(np.array(m), -1, 0)


def evaluate(joints: list[dict], values: np.ndarray) -> np.ndarray:
    """World positions ``(N, J, 3)``: local = Translate(OFFSET or position channels) @ R_c1 @ R_c2 @ R_c3."""
    n = len(values)
    world_r, world_t, out, col = [], [], np.zeros((n, len(joints), 3)), 0
    for k, jt in enumerate(joints):
        t = np.tile(np.asarray(jt["offset"], float), (n, 1))
        r = np.tile(np.eye(3), (n, 1, 1))
        for ch in jt.get("channels", []):
            if ch.endswith("position"):
                t[:, "XYZ".index(ch[0])] = values[:, col]
            else:
                r = r @ rot_axis(ch[0], values[:, col])
            col += 1
        p = jt["parent"]
        if p >= 0:
            t = world_t[p] + np.einsum("nab,nb->na", world_r[p], t)
            r = world_r[p] @ r
        world_r.append(r)
        world_t.append(t)
        out[:, k] = t
    return out


def parse_plain(text: str) -> tuple[list[dict], np.ndarray, float]:
    """A minimal parser for well-formed files (separate from the reader's), End Sites as joints."""
    head, motion = text.split("MOTION")
    tok = head.split()
    joints, stack, i = [], [], 1
    while i < len(tok):
        if tok[i] in ("ROOT", "JOINT"):
            joints.append({"name": tok[i + 1], "parent": stack[-1] if stack else -1, "channels": []})
            i += 2
        elif tok[i] == "End":
            joints.append({"name": "end", "parent": stack[-1], "channels": []})
            i += 2
        elif tok[i] == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif tok[i] == "}":
            stack.pop()
            i += 1
        elif tok[i] == "OFFSET":
            joints[-1 if not stack else stack[-1]]["offset"] = [float(x) for x in tok[i + 1 : i + 4]]
            i += 4
        elif tok[i] == "CHANNELS":
            n = int(tok[i + 1])
            joints[stack[-1]]["channels"] = tok[i + 2 : i + 2 + n]
            i += 2 + n
    lines = motion.strip().splitlines()
    frame_time = float(lines[1].split(":")[1])
    values = np.array([[float(x) for x in ln.split()] for ln in lines[2:] if ln.strip()])
    return joints, values, frame_time


def bvh_text(joints: list[dict], values: np.ndarray, frame_time: float = 1 / 60, frames: int | None = None) -> str:
    """BVH text for joints in depth-first order (``end`` marks End Sites)."""
    out, open_ = ["HIERARCHY"], []
    for k, jt in enumerate(joints):
        while open_ and open_[-1] != jt["parent"]:
            open_.pop()
            out.append("\t" * len(open_) + "}")
        ind = "\t" * len(open_)
        kind = "End Site" if jt.get("end") else ("ROOT " if jt["parent"] < 0 else "JOINT ") + jt["name"]
        out += [ind + kind, ind + "{", ind + "\tOFFSET " + " ".join(f"{v:.6f}" for v in jt["offset"])]
        if jt.get("channels"):
            out.append(ind + f"\tCHANNELS {len(jt['channels'])} " + " ".join(jt["channels"]))
        open_.append(k)
    while open_:
        open_.pop()
        out.append("\t" * len(open_) + "}")
    out += ["MOTION", f"Frames: {len(values) if frames is None else frames}", f"Frame Time: {frame_time:.8f}"]
    out += [" ".join(f"{v:.6f}" for v in row) for row in values]
    return "\n".join(out) + "\n"


R_ZXY = ["Zrotation", "Xrotation", "Yrotation"]
POS = ["Xposition", "Yposition", "Zposition"]
#: Mixed channel orders, position channels on non-root joints (one interleaved), End Sites, a branch.
MIXED = [
    {"name": "hips", "parent": -1, "offset": [0.1, 0.9, -0.2], "channels": POS + R_ZXY},
    {"name": "spine", "parent": 0, "offset": [0, 0.2, 0], "channels": ["Xrotation", "Yrotation", "Zrotation"]},
    {
        "name": "neck",
        "parent": 1,
        "offset": [0.01, 0.25, 0.02],
        "channels": ["Yrotation", "Xposition", "Zrotation", "Yposition", "Xrotation", "Zposition"],
    },
    {"name": "head", "parent": 2, "offset": [0, 0.1, 0.05], "channels": ["Yrotation", "Zrotation", "Xrotation"]},
    {"name": "head_end", "parent": 3, "offset": [0, 0.1, 0], "end": True},
    {"name": "leg", "parent": 0, "offset": [0.1, -0.1, 0], "channels": ["Zrotation", "Yrotation", "Xrotation"]},
    {"name": "foot", "parent": 5, "offset": [0, -0.4, 0.1], "channels": POS + ["Xrotation", "Zrotation"]},
    {"name": "foot_end", "parent": 6, "offset": [0, 0, 0.1], "end": True},
]


def random_values(joints: list[dict], n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cols = []
    for jt in joints:
        for ch in jt.get("channels", []):
            cols.append(rng.uniform(-0.3, 0.3, n) if "position" in ch else rng.uniform(-180, 180, n))
    return np.stack(cols, axis=1)


def write(tmp_path, text: str | bytes, name: str = "clip.bvh"):
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


def key_times(n: int, fps: float) -> np.ndarray:
    return np.arange(n) / fps


# ---------------------------------------------------------------- the real CMU file


def test_cmu_01_01_matches_direct_evaluation():
    path = asset("bvh/01_01.bvh")
    joints, values, frame_time = parse_plain(path.read_text())
    res = read_bvh(path, units="m", sample_times=key_times(len(values), 120.0))
    clip = res.clips[0]
    assert clip.skeleton.num_joints == 38 and len(clip.meta["bvh_end_sites"]) == 7
    assert clip.motion.num_frames == len(values) == 2752 and clip.provenance.source_fps == 120.0
    assert clip.meta["source_frame_time"] == pytest.approx(frame_time)
    expect = evaluate(joints, values)
    err = np.abs(clip.world()[1] - expect).max()
    assert err <= 1e-4 * clip.skeleton.extent(), err
    assert np.allclose(clip.skeleton.rest_rotations, [1, 0, 0, 0])
    assert res.assets[0].mesh is None and not clip.has_skin


def test_cmu_default_read_resamples_and_converts_units():
    path = asset("bvh/01_01.bvh")
    metres = read_bvh(path, units="m", sample_times=key_times(2752, 120.0)).clips[0].world()[1]
    clip = read_file(path).clips[0]  # auto units, 30 fps
    assert clip.motion.fps == 30.0 and clip.motion.num_frames == 688  # every 4th of 2752 frames at 120 fps
    # the CMU database's own unit (an inch / 0.45), recognised from its skeleton: 1.45 m, not 0.65 m as inches
    assert clip.meta["units"] == "cmu" and clip.meta["unit_scale"] == pytest.approx(0.0254 / 0.45)
    ev = clip.meta["units_evidence"]
    assert ev["rule"].startswith("cmu_skeleton") and ev["height_m_if"]["inch"] < 0.7
    assert 1.4 < np.ptp(clip.skeleton.rest_positions[:, 1]) < 1.9
    np.testing.assert_allclose(clip.world()[1], 0.0254 / 0.45 * metres[::4], atol=1e-5)
    np.testing.assert_array_equal(clip.meta["source_frames"], np.arange(0, 2752, 4))


# ---------------------------------------------------------------- generated fixtures


def test_mixed_channel_orders_and_six_channel_joints(tmp_path):
    values = random_values(MIXED, 25)
    p = write(tmp_path, bvh_text(MIXED, values))
    clip = read_bvh(p, units="m", sample_times=key_times(25, 60.0)).clips[0]
    np.testing.assert_allclose(clip.world()[1], evaluate(MIXED, values), atol=1e-5)
    assert clip.skeleton.joint_names[4] == "head_End" and clip.meta["bvh_end_sites"] == [4, 7]
    # joints without position channels carry no elastic offset; the 6-channel neck does
    o = clip.motion.offsets
    assert not np.any(o[:, [1, 3, 4, 5, 7]]) and np.abs(o[:, 2]).max() > 0.1


def test_units_and_z_up(tmp_path):
    values = random_values(MIXED, 10, seed=3)
    p = write(tmp_path, bvh_text(MIXED, values))
    base = read_bvh(p, units="m", sample_times=key_times(10, 60.0)).clips[0].world()[1]
    cm = read_bvh(p, units="cm", sample_times=key_times(10, 60.0)).clips[0]
    np.testing.assert_allclose(cm.world()[1], 0.01 * base, atol=1e-7)
    assert cm.meta["unit_scale"] == 0.01 and not cm.meta["units_auto"]
    z = read_bvh(p, units="m", up="z", sample_times=key_times(10, 60.0)).clips[0].world()[1]
    np.testing.assert_allclose(z, np.stack([base[..., 0], base[..., 2], -base[..., 1]], -1), atol=1e-5)
    big = [dict(jt, offset=[100 * v for v in jt["offset"]]) for jt in MIXED]  # a 1.3 m skeleton in cm
    auto = read_bvh(write(tmp_path, bvh_text(big, values), "big.bvh")).clips[0]
    assert auto.meta["units"] == "cm" and auto.meta["units_auto"]
    ev = auto.meta["units_evidence"]
    assert ev["rule"].startswith("skeleton_size") and ev["size_file_units"] > 100
    assert ev["height_m_if"]["cm"] == pytest.approx(np.ptp(auto.skeleton.rest_positions[:, 1]), rel=1e-5)
    assert "given" in cm.meta["units_evidence"]["rule"]


def test_resampling_slerps_between_keys(tmp_path):
    values = random_values(MIXED, 7, seed=5)
    values[:, 3:6] = np.linspace(0, 40, 7)[:, None]  # root rotation sweeps smoothly
    p = write(tmp_path, bvh_text(MIXED, values, frame_time=1 / 60))
    keys = read_bvh(p, units="m", sample_times=key_times(7, 60.0)).clips[0]
    half = read_bvh(p, units="m", sample_times=(np.arange(6) + 0.5) / 60).clips[0]
    mid = quat.slerp(keys.motion.rotations[:-1], keys.motion.rotations[1:], 0.5)
    np.testing.assert_allclose(quat.canonical(half.motion.rotations), quat.canonical(mid), atol=1e-6)
    np.testing.assert_allclose(
        half.motion.offsets, 0.5 * (keys.motion.offsets[:-1] + keys.motion.offsets[1:]), atol=1e-6
    )
    at30 = read_bvh(p, units="m", fps=30.0).clips[0]
    assert at30.motion.num_frames == 4 and at30.provenance.source_fps == 60.0
    np.testing.assert_allclose(at30.world()[1], keys.world()[1][::2], atol=1e-6)


@pytest.mark.parametrize("frames", [3, 40])
def test_header_frame_count_disagrees(tmp_path, frames):
    values = random_values(MIXED, 12)
    res = read_bvh(
        write(tmp_path, bvh_text(MIXED, values, frames=frames)), units="m", sample_times=key_times(12, 60.0)
    )
    assert res.clips[0].meta["source_num_frames"] == 12 and res.clips[0].meta["bvh_header_frames"] == frames
    assert any("rows follow" in w for w in res.warnings)
    np.testing.assert_allclose(res.clips[0].world()[1], evaluate(MIXED, values), atol=1e-5)


def test_partial_last_row_dropped(tmp_path):
    values = random_values(MIXED, 6)
    text = bvh_text(MIXED, values)
    text = text[: text.rstrip().rfind(" ")] + "\n"  # cut the last row short by one value
    res = read_bvh(write(tmp_path, text), units="m", sample_times=key_times(5, 60.0))
    assert res.clips[0].meta["source_num_frames"] == 5 and any("partial last" in w for w in res.warnings)


def test_several_roots_get_a_synthetic_root(tmp_path):
    second = [dict(jt, parent=jt["parent"] + (len(MIXED) if jt["parent"] >= 0 else 0)) for jt in MIXED[:5]]
    joints = MIXED + second
    values = random_values(joints, 8)
    clip = read_bvh(write(tmp_path, bvh_text(joints, values)), units="m", sample_times=key_times(8, 60.0)).clips[0]
    assert clip.meta["synthetic_root"] and clip.skeleton.joint_names[0] == "BVH_Root"
    assert list(clip.skeleton.parents[[1, 1 + len(MIXED)]]) == [0, 0]
    np.testing.assert_allclose(clip.world()[1][:, 1:], evaluate(joints, values), atol=1e-5)
    np.testing.assert_allclose(clip.world()[1][:, 0], 0.0)


def _cut_in_hierarchy():
    text = bvh_text(MIXED, random_values(MIXED, 3))
    return text[: text.index("JOINT neck") + 30]


def _cut_in_header():
    text = bvh_text(MIXED, random_values(MIXED, 3))
    return text[: text.index("Frames:") + 10]


def _nan_row():
    values = random_values(MIXED, 4)
    values[2, 5] = np.nan
    return bvh_text(MIXED, values)


@pytest.mark.parametrize(
    "make, reason",
    [
        (lambda: "", "empty_file"),
        (_cut_in_hierarchy, "truncated"),
        (_cut_in_header, "truncated"),
        (lambda: bvh_text(MIXED, random_values(MIXED, 3)).split("MOTION")[0], "truncated"),
        (lambda: bytes(range(256)) * 8, "parse_error"),
        (lambda: "HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Qrotation Y Z\n}\n", "parse_error"),
        (lambda: bvh_text(MIXED, random_values(MIXED, 3)).replace("Frame Time: ", "Frame Time: fast"), "parse_error"),
        (lambda: bvh_text(MIXED, random_values(MIXED, 3)).replace("0.1", "zz", 1), "parse_error"),
        (_nan_row, "non_finite"),
    ],
)
def test_bad_files_fail_with_a_reason(tmp_path, make, reason):
    p = write(tmp_path, make())
    with pytest.raises(IngestError) as e:
        read_bvh(p)
    assert e.value.reason == reason, e.value
    assert str(p) in str(e.value)


def test_every_cut_before_the_rows_is_truncated(tmp_path):
    text = bvh_text(MIXED, random_values(MIXED, 3))
    end = text.index("Frame Time:") + len("Frame Time: 0.0166")
    for cut in range(12, end, 3):
        with pytest.raises(IngestError) as e:
            read_bvh(write(tmp_path, text[:cut]))
        assert e.value.reason == "truncated", (cut, text[max(0, cut - 20) : cut], e.value)


def test_limits(tmp_path):
    p = write(tmp_path, bvh_text(MIXED, random_values(MIXED, 30)))
    for limits in (Limits(max_joints=4), Limits(max_frames=10), Limits(max_file_bytes=100)):
        with pytest.raises(IngestError) as e:
            read_bvh(p, limits=limits)
        assert e.value.reason == "too_large"


def test_deep_chain_does_not_recurse(tmp_path):
    chain = [{"name": "j0", "parent": -1, "offset": [0, 0, 0], "channels": POS + R_ZXY}]
    chain += [{"name": f"j{k}", "parent": k - 1, "offset": [0, 0.01, 0], "channels": R_ZXY} for k in range(1, 1500)]
    values = random_values(chain, 2) * 0.01
    clip = read_bvh(write(tmp_path, bvh_text(chain, values)), units="m", sample_times=key_times(2, 60.0)).clips[0]
    assert clip.skeleton.num_joints == 1500
    np.testing.assert_allclose(clip.world()[1], evaluate(chain, values), atol=1e-4)


# ---------------------------------------------------------------- writer


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_to_euler_inverts_from_euler(order):
    rng = np.random.default_rng(1)
    q = quat.normalize(rng.normal(size=(500, 4)))
    assert quat.angle_between(quat.from_euler(to_euler(q, order), order), q).max() < 1e-6
    ang = rng.uniform(-180, 180, (50, 3))
    ang[:, 1] = np.where(rng.random(50) < 0.5, 90.0, -90.0)  # gimbal lock
    q = quat.from_euler(ang, order)
    assert quat.angle_between(quat.from_euler(to_euler(q, order), order), q).max() < 1e-6


@pytest.mark.parametrize("seed, positions, order", [(0, "auto", "ZXY"), (1, "all", "ZXY"), (2, "auto", "XYZ")])
def test_write_read_round_trip_synthetic(tmp_path, seed, positions, order):
    clip = synthetic.make_clip(seed, num_joints=24, num_frames=30)
    rng = np.random.default_rng(seed)
    skel = clip.skeleton
    motion = synthetic.random_motion(skel, 30, rng, elastic=0.02)  # elastic offsets on every joint
    clip = clip.replace(motion=motion)
    file_order = write_bvh(clip, tmp_path / "rt.bvh", order=order, positions=positions)
    back = read_bvh(tmp_path / "rt.bvh", units="m", sample_times=key_times(30, 30.0)).clips[0]
    assert sorted(file_order) == list(range(skel.num_joints)) and back.provenance.source_fps == 30.0
    expect = clip.world()[1][:, file_order]
    assert np.abs(back.world()[1] - expect).max() <= 1e-5 * skel.extent()


def test_write_read_round_trip_rest_rotations_and_leaves(tmp_path):
    clip = synthetic.make_clip(7, num_joints=12, num_frames=10)  # random rest rotations, root motion
    assert not np.allclose(clip.skeleton.rest_rotations, [1, 0, 0, 0])
    order = write_bvh(clip, tmp_path / "rt.bvh")
    back = read_bvh(tmp_path / "rt.bvh", units="m", sample_times=key_times(10, 30.0)).clips[0]
    leaves = [k for k in range(12) if k not in set(clip.skeleton.parents[1:])]
    assert sorted(order[back.meta["bvh_end_sites"]]) == leaves  # leaves without offsets became End Sites
    assert np.abs(back.world()[1] - clip.world()[1][:, order]).max() <= 1e-5 * clip.skeleton.extent()


def test_bvh_to_bvh_round_trip_of_cmu(tmp_path):
    path = asset("bvh/01_01.bvh")
    clip = read_bvh(path, units="m", sample_times=key_times(300, 120.0)).clips[0]
    clip = clip.replace(motion=clip.motion.__class__(120.0, clip.motion.rotations, clip.motion.offsets))
    order = write_bvh(clip, tmp_path / "cmu.bvh")
    np.testing.assert_array_equal(order, np.arange(38))  # file order is already depth-first
    back = read_bvh(tmp_path / "cmu.bvh", units="m", sample_times=key_times(300, 120.0)).clips[0]
    assert back.meta["bvh_end_sites"] == clip.meta["bvh_end_sites"]
    assert np.abs(back.world()[1] - clip.world()[1]).max() <= 1e-5 * clip.skeleton.extent()


def test_records_round_trip(tmp_path):
    from mobjaverse import records

    res = read_bvh(write(tmp_path, bvh_text(MIXED, random_values(MIXED, 9))))
    clip = records.row_to_clip(records.clip_to_row(res.clips[0]))
    records.row_to_asset(records.asset_to_row(res.assets[0]))
    np.testing.assert_array_equal(clip.motion.offsets, res.clips[0].motion.offsets)
    assert clip.meta["bvh_end_sites"] == [4, 7] and clip.provenance.source_fps == 60.0

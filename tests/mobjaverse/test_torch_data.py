"""The torch Dataset, the padding collate (the batch contract), the balanced sampler and DataLoader workers."""

from __future__ import annotations

import pickle
from collections import Counter

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from mobjaverse import records, synthetic
from mobjaverse.shards import write_table
from mobjaverse.torch_data import ClipWindowDataset, TopologyBalancedSampler, collate, epoch_draws, make_loader

WINDOW = 16
# three topologies, unbalanced like the public release: 24 "bipeds", 6 and 3 others
SHAPES = [
    (synthetic.creature_parents(2, spine=3, leg_len=2), 24),
    (synthetic.creature_parents(4), 6),
    (synthetic.creature_parents(0, spine=2, head=1), 3),
]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("torchds")
    rng = np.random.default_rng(3)
    clips, i = [], 0
    for parents, count in SHAPES:
        for _ in range(count):
            t = int(rng.choice([4, 12, 40, 70]))
            c = synthetic.make_clip(
                i,
                parents=parents,
                num_frames=t,
                skinned=i % 2 == 0,
                fps=30.0 if i % 2 else 24.0,
                category="biped" if len(parents) == len(SHAPES[0][0]) else "others",
            )
            clips.append(c.replace(meta_update={"split": "train" if i % 4 else "val_seen"}))
            i += 1
    write_table(root, "clips", (records.clip_to_row(c) for c in clips), max_row_group_rows=5)
    return root


def test_windows_crop_long_clips_and_keep_short_ones(root):
    ds = ClipWindowDataset(root, window=WINDOW, seed=1)
    assert len(ds) == sum(n for _, n in SHAPES)
    seen_crop = False
    for i in range(len(ds)):
        it = ds[i]
        src = ds.reader.row(int(ds.indices[i]))
        t = src["num_frames"]
        n = min(t, WINDOW)
        assert it["rotations"].shape == (n, src["num_joints"], 4) and it["offsets"].shape == (n, src["num_joints"], 3)
        assert 0 <= it["start"] <= max(0, t - WINDOW)
        np.testing.assert_array_equal(it["rotations"], src["rotations"][it["start"] : it["start"] + n])
        np.testing.assert_array_equal(it["offsets"], src["offsets"][it["start"] : it["start"] + n])
        seen_crop |= it["start"] > 0
    assert seen_crop, "random crops should start past frame 0 sometimes"


def test_crops_are_deterministic_per_seed_epoch_index(root):
    ds = ClipWindowDataset(root, window=WINDOW, seed=5)
    starts = [ds[i]["start"] for i in range(len(ds))]
    assert starts == [ClipWindowDataset(root, window=WINDOW, seed=5)[i]["start"] for i in range(len(ds))]
    ds.set_epoch(1)
    assert ds.epoch == 1
    assert [ds[i]["start"] for i in range(len(ds))] != starts
    ds.set_epoch(0)
    assert [ds[i]["start"] for i in range(len(ds))] == starts
    assert [ClipWindowDataset(root, window=WINDOW, seed=6)[i]["start"] for i in range(len(ds))] != starts
    fixed = ClipWindowDataset(root, window=WINDOW, random_crop=False)
    assert all(fixed[i]["start"] == 0 for i in range(len(fixed)))
    whole = ClipWindowDataset(root, window=None)
    assert [len(whole[i]["rotations"]) for i in range(len(whole))] == whole.num_frames.tolist()


def _neighbours(parents: np.ndarray, j: int, jmax: int) -> np.ndarray:
    m = np.eye(jmax, dtype=bool)
    for i in range(1, j):
        m[i, parents[i]] = m[parents[i], i] = True
    return m


def test_collate_returns_the_batch_contract(root):
    ds = ClipWindowDataset(root, window=WINDOW, seed=2)
    items = [ds[i] for i in (0, 25, 31, 3)]  # three topologies, mixed lengths
    b = collate(items)
    bsz, jmax = 4, max(len(it["parents"]) for it in items)
    spec = {
        "rotations": (torch.float32, (bsz, WINDOW, jmax, 4)),
        "offsets": (torch.float32, (bsz, WINDOW, jmax, 3)),
        "rest_rotations": (torch.float32, (bsz, jmax, 4)),
        "rest_positions": (torch.float32, (bsz, jmax, 3)),
        "parents": (torch.int64, (bsz, jmax)),
        "joint_mask": (torch.bool, (bsz, jmax)),
        "frame_mask": (torch.bool, (bsz, WINDOW)),
        "neighbour_mask": (torch.bool, (bsz, jmax, jmax)),
        "depth": (torch.int64, (bsz, jmax)),
        "joint_skin_weight": (torch.float32, (bsz, jmax)),
        "num_joints": (torch.int64, (bsz,)),
        "num_frames": (torch.int64, (bsz,)),
        "fps": (torch.float32, (bsz,)),
        "start": (torch.int64, (bsz,)),
    }
    for k, (dtype, shape) in spec.items():
        assert b[k].dtype == dtype and tuple(b[k].shape) == shape, k
    assert b["clip_id"] == [it["clip_id"] for it in items]
    assert b["topology_hash"] == [it["topology_hash"] for it in items]
    assert len(set(b["topology_hash"])) == 3
    for k, it in enumerate(items):
        j, t = len(it["parents"]), len(it["rotations"])
        assert b["num_joints"][k] == j and b["num_frames"][k] == t and b["start"][k] == it["start"]
        assert b["joint_mask"][k].tolist() == [x < j for x in range(jmax)]
        assert b["frame_mask"][k].tolist() == [x < t for x in range(WINDOW)]
        np.testing.assert_array_equal(b["rotations"][k, :t, :j].numpy(), it["rotations"])
        np.testing.assert_array_equal(b["offsets"][k, :t, :j].numpy(), it["offsets"])
        np.testing.assert_array_equal(b["rest_positions"][k, :j].numpy(), it["rest_positions"])
        # padding: identity rotations, zero offsets and positions, parent -1, depth 0, weight 0
        assert torch.all(b["rotations"][k, t:] == torch.tensor([1.0, 0, 0, 0]))
        assert torch.all(b["rotations"][k, :, j:] == torch.tensor([1.0, 0, 0, 0]))
        assert torch.all(b["rest_rotations"][k, j:] == torch.tensor([1.0, 0, 0, 0]))
        assert not b["offsets"][k, t:].any() and not b["offsets"][k, :, j:].any()
        assert not b["rest_positions"][k, j:].any() and not b["joint_skin_weight"][k, j:].any()
        assert torch.all(b["parents"][k, j:] == -1) and b["parents"][k, 0] == -1
        assert not b["depth"][k, j:].any()
        parents = it["parents"]
        depth = [0] * j
        for x in range(1, j):
            depth[x] = depth[parents[x]] + 1
        assert b["depth"][k, :j].tolist() == depth
        np.testing.assert_array_equal(b["neighbour_mask"][k].numpy(), _neighbours(parents, j, jmax))
        assert b["fps"][k] == pytest.approx(it["fps"])
    assert b["neighbour_mask"].any(-1).all(), "no attention row may be fully masked"
    # padded joints see only themselves
    pad = ~b["joint_mask"]
    assert torch.all(b["neighbour_mask"].sum(-1)[pad] == 1)


def test_split_min_frames_and_extra_columns(root):
    all_ = ClipWindowDataset(root, window=WINDOW)
    val = ClipWindowDataset(root, window=WINDOW, split="val_seen", columns=["split", "category"])
    train = ClipWindowDataset(root, window=WINDOW, split=["train"])
    assert len(val) + len(train) == len(all_) and len(val) > 0
    assert all(val[i]["extra"]["split"] == "val_seen" for i in range(len(val)))
    assert collate([val[0], val[1]])["extra"]["split"] == ["val_seen", "val_seen"]
    long_ = ClipWindowDataset(root, window=WINDOW, min_frames=40)
    assert len(long_) < len(all_) and (long_.num_frames >= 40).all()
    assert len(ClipWindowDataset(root, window=WINDOW, split="nope")) == 0
    with pytest.raises(IndexError):
        all_[len(all_)]
    with pytest.raises(ValueError, match="window"):
        ClipWindowDataset(root, window=0)


def test_sampler_balances_topologies(root):
    ds = ClipWindowDataset(root, window=WINDOW)
    assert Counter(ds.topology_hashes).most_common(1)[0][1] == 24
    s = TopologyBalancedSampler(ds, num_samples=9000, seed=0)
    freq = Counter(ds.topology_hashes[i] for i in s)
    assert len(freq) == 3
    assert all(abs(v / 9000 - 1 / 3) < 0.03 for v in freq.values()), freq
    # within a topology, clips are uniform
    biped = ds.topology_hashes[0]
    draws = TopologyBalancedSampler(ds, num_samples=24_000, seed=1)
    per_clip = Counter(i for i in draws if ds.topology_hashes[i] == biped)
    assert len(per_clip) == 24 and max(per_clip.values()) < 2 * min(per_clip.values())
    # reproducible per (seed, epoch), different across epochs
    a, b = TopologyBalancedSampler(ds, seed=3), TopologyBalancedSampler(ds, seed=3)
    first = list(a)
    assert first == list(b) and list(a) != first
    a.set_epoch(0)
    assert list(a) == first
    without = list(TopologyBalancedSampler(ds, replacement=False, seed=0))
    assert sorted(without) == list(range(len(ds)))
    with pytest.raises(ValueError):
        TopologyBalancedSampler([])


def test_dataloader_with_two_workers_matches_one_process(root):
    one = [b for b in make_loader(root, batch_size=8, window=WINDOW, num_workers=0, seed=4)]
    two = [b for b in make_loader(root, batch_size=8, window=WINDOW, num_workers=2, seed=4)]
    assert len(one) == len(two) == 5
    for x, y in zip(one, two, strict=True):
        assert x["clip_id"] == y["clip_id"]
        for k in ("rotations", "offsets", "neighbour_mask", "start", "frame_mask"):
            assert torch.equal(x[k], y[k]), k
    assert Counter(h for b in one for h in b["topology_hash"]).most_common(1)[0][1] < 24
    plain = make_loader(root, batch_size=8, window=WINDOW, balanced=False)
    assert sorted(c for b in plain for c in b["clip_id"]) == sorted(
        ClipWindowDataset(root).reader.read_column("clip_id").to_pylist()
    )


def test_dataset_pickles_and_workers_open_their_own_files(root):
    ds = ClipWindowDataset(root, window=WINDOW, seed=9)
    _ = ds[0]  # open files and build views in this process
    clone = pickle.loads(pickle.dumps(ds))
    assert clone.reader._ipc == {} and clone.reader._views == {}
    assert clone[3]["clip_id"] == ds[3]["clip_id"] and clone[3]["start"] == ds[3]["start"]
    loader = DataLoader(ds, batch_size=4, num_workers=1, collate_fn=collate, multiprocessing_context="spawn")
    ids = [c for b in loader for c in b["clip_id"]]
    assert ids == [ds[i]["clip_id"] for i in range(len(ds))]


def test_whole_batch_epochs_cover_the_dataset_about_once(root):
    assert [epoch_draws(n, 16) for n in (1, 15, 16, 55, 64)] == [16, 16, 16, 48, 64]
    loader = make_loader(root, batch_size=4, window=WINDOW, whole_batches=True)
    n = len(loader.dataset)
    assert len(loader.sampler) == epoch_draws(n, 4) and len(list(loader)) == epoch_draws(n, 4) // 4
    assert all(len(b["clip_id"]) == 4 for b in loader)
    with pytest.raises(ValueError, match="not both"):
        make_loader(root, batch_size=4, window=WINDOW, whole_batches=True, num_samples=8)

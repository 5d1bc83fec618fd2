import csv

import pytest
import torch

from mobjaverse.shards import ShardReader
from mobjaverse.synthetic.topologies import write_dataset, write_unsplit
from topocap_model import checkpoint as ckpt
from topocap_model.baselines import BASELINES
from topocap_model.cli import main
from topocap_model.train import TrainConfig, load_config, lr_at
from topocap_model.training.optim import budget_fraction

torch.set_num_threads(1)

CONFIG = """
model:
  preset: smoke
train:
  steps: {steps}
  batch_size: 2
  window: 8
  warmup: 2
  log_every: 2
  ckpt_every: 3
  ema: 0.9
"""


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("tc") / "data"
    write_dataset(
        root, clips_per_topology=2, frames=16, seen=((2, 3, 2, 0, 1), (0, 4, 0, 0, 1)), unseen=((4, 3, 1, 1, 1),)
    )
    return root


def _config(tmp_path, steps):
    p = tmp_path / f"c{steps}.yaml"
    p.write_text(CONFIG.format(steps=steps))
    return p


def test_train_eval_retarget_end_to_end(data, tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        main(
            ["train", "cvae", "--data", str(data), "--config", str(_config(tmp_path, 4)), "--out", str(run), "--quiet"]
        )
        == 0
    )
    assert (run / "final.pt").is_file() and (run / "last.pt").is_file()
    rows = list(csv.DictReader(open(run / "log.csv")))
    assert [int(r["step"]) for r in rows] == [2, 4] and all(float(r["loss"]) > 0 for r in rows)
    capsys.readouterr()
    assert main(["eval", "cvae", "--data", str(data), "--checkpoint", str(run / "final.pt")]) == 0
    table = capsys.readouterr().out
    assert "val_seen" in table and "val_unseen" in table and "MPJPE (mm)" in table
    vals = [[c.strip() for c in line.split("|")] for line in table.splitlines() if line.startswith("| val_")]
    assert [v[2] for v in vals] == ["cvae", *BASELINES] * 2  # model, then the baselines
    assert all(float(v[4]) > 0 for v in vals)  # MPJPE of an untrained model (and of the baselines) is not zero
    reader = ShardReader(data, "clips")
    src, tgt = reader.clip(0), reader.clip(len(reader) - 1)
    assert src.skeleton.topology_hash != tgt.skeleton.topology_hash
    out = tmp_path / "rt"
    assert (
        main(
            [
                "retarget",
                "--checkpoint",
                str(run / "final.pt"),
                "--data",
                str(data),
                "--source",
                src.clip_id,
                "--target",
                str(len(reader) - 1),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    result = ShardReader(out, "clips").clip(0)
    assert result.skeleton.num_joints == tgt.skeleton.num_joints
    assert result.motion.num_frames == src.motion.num_frames
    assert result.meta["retarget_source"] == src.clip_id
    assert (out / "retarget.bvh").read_text().startswith("HIERARCHY")
    assert (out / "retarget.glb").stat().st_size > 0


def test_threads_option_sets_torchs_threads(data, tmp_path):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert (
            main(
                [
                    "train",
                    "cvae",
                    "--data",
                    str(data),
                    "--config",
                    str(_config(tmp_path, 2)),
                    "--out",
                    str(tmp_path / "run"),
                    "--threads",
                    "1",
                    "--quiet",
                ]
            )
            == 0
        )
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    with pytest.raises(SystemExit):
        main(["train", "cvae", "--data", str(data), "--threads", "0"])


def test_checkpoint_round_trip_and_resume(data, tmp_path):
    run = tmp_path / "run"
    assert (
        main(
            ["train", "cvae", "--data", str(data), "--config", str(_config(tmp_path, 3)), "--out", str(run), "--quiet"]
        )
        == 0
    )
    state = torch.load(run / "last.pt", weights_only=True)
    assert state["step"] == 3 and state["model_config"]["dim"] == 32
    model, _ = ckpt.load_model(run / "last.pt", use_ema=False)
    for k, v in model.state_dict().items():
        assert torch.equal(v, state["model"][k])
    assert (
        main(
            [
                "train",
                "cvae",
                "--data",
                str(data),
                "--config",
                str(_config(tmp_path, 6)),
                "--out",
                str(run),
                "--resume",
                "--quiet",
            ]
        )
        == 0
    )
    resumed = torch.load(run / "last.pt", weights_only=True)
    assert resumed["step"] == 6
    assert resumed["optimizer"]["state"][0]["step"].item() == 6  # the optimizer continued, not restarted
    steps = [int(r["step"]) for r in csv.DictReader(open(run / "log.csv"))]
    assert steps == [2, 3, 4, 6]
    assert any(not torch.equal(state["model"][k], resumed["model"][k]) for k in state["model"])


def test_unsplit_data_trains_on_all_clips(tmp_path):
    data = write_unsplit(tmp_path / "d", n=3, frames=10)
    run = tmp_path / "run"
    assert (
        main(
            ["train", "cvae", "--data", str(data), "--config", str(_config(tmp_path, 2)), "--out", str(run), "--quiet"]
        )
        == 0
    )
    assert (run / "final.pt").is_file()


def test_bad_inputs_give_clear_errors(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  preset: smoke\n  widht: 3\n")
    with pytest.raises(ValueError, match="widht"):
        load_config(bad)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert main(["eval", "cvae", "--data", str(tmp_path), "--checkpoint", str(tmp_path / "junk.pt")]) == 2
    assert "junk.pt" in capsys.readouterr().err


def test_schedule_warmup_then_cosine():
    cfg = TrainConfig(steps=100, warmup=10, min_lr_ratio=0.1)
    assert lr_at(0, cfg) == pytest.approx(0.1) and lr_at(9, cfg) == pytest.approx(1.0)
    assert lr_at(10, cfg) == pytest.approx(1.0) and lr_at(100, cfg) == pytest.approx(0.1)
    assert lr_at(55, cfg) == pytest.approx(0.55)
    budget = TrainConfig(steps=10**6, warmup=10, min_lr_ratio=0.1, max_minutes=1.0)
    assert lr_at(20, budget, elapsed_s=30.0) == pytest.approx(0.55)  # half the time budget: half the cosine
    assert lr_at(20, budget, elapsed_s=60.0) == pytest.approx(0.1)


def test_budget_fraction_is_whichever_budget_runs_out_first():
    cfg = TrainConfig(steps=100)
    assert budget_fraction(0, cfg) == 0.0 and budget_fraction(25, cfg) == pytest.approx(0.25)
    assert budget_fraction(250, cfg) == 1.0
    budget = TrainConfig(steps=100, max_minutes=2.0)
    assert budget_fraction(10, budget, elapsed_s=60.0) == pytest.approx(0.5)  # the time runs out first
    assert budget_fraction(80, budget, elapsed_s=60.0) == pytest.approx(0.8)  # the steps do
    assert budget_fraction(10, budget, elapsed_s=600.0) == 1.0


def test_train_split_values(tmp_path):
    from mobjaverse import synthetic
    from mobjaverse.records import clip_to_row
    from mobjaverse.shards import ShardWriter
    from topocap_model.train import train_split

    def write(root, splits):
        with ShardWriter(root, "clips") as w:
            for i, s in enumerate(splits):
                clip = synthetic.make_clip(i, num_joints=4, num_frames=4)
                w.write(clip_to_row(clip.replace(meta_update={"split": s}) if s else clip))
        return root

    assert train_split(write(tmp_path / "a", [None, None])) is None
    assert train_split(write(tmp_path / "b", ["train", "val_seen"])) == "train"
    assert train_split(write(tmp_path / "c", ["train", None, "val_unseen"])) == ["train", None]
    with pytest.raises(ValueError, match="none is 'train'"):
        train_split(write(tmp_path / "d", ["val_seen", "val_unseen"]))


def test_augment_reaches_the_cvae_loader_and_the_flow_model_refuses_it(data, tmp_path):
    from mobjaverse.augment import MotionAugment
    from topocap_model import registry

    ov = ["model.augment={mirror: 0.5, speed: [0.8, 1.25]}"]
    mcfg, tcfg = load_config(_config(tmp_path, 2), "cvae", ov)
    assert mcfg.augment == {"mirror": 0.5, "speed": [0.8, 1.25]}
    loader = registry.get("cvae").loader(data, tcfg, mcfg, "train", 0)
    assert loader.dataset.augment == MotionAugment(mirror=0.5, speed=(0.8, 1.25))
    assert (
        registry.get("cvae").loader(data, tcfg, load_config(_config(tmp_path, 2))[0], "train", 0).dataset.augment
        is None
    )
    run = tmp_path / "aug"
    assert (
        main(
            [
                "train",
                "cvae",
                "--data",
                str(data),
                "--config",
                str(_config(tmp_path, 2)),
                "--out",
                str(run),
                "--quiet",
                *ov,
            ]
        )
        == 0
    )
    assert torch.load(run / "final.pt", weights_only=True)["model_config"]["augment"]["mirror"] == 0.5
    with pytest.raises(ValueError, match="unknown model keys"):  # the flow model's videos show the clips as stored
        load_config(_config(tmp_path, 2), "flow", ov)
    with pytest.raises(ValueError, match="augment"):  # no longer a training option of every model
        load_config(_config(tmp_path, 2), "cvae", ["train.augment={mirror: 0.5}"])


def test_training_windows_change_between_draws_of_a_clip(data, tmp_path):
    """A window is drawn per (seed, epoch, clip): the training loaders' epochs are about one pass, so a clip
    drawn again a few steps later gets another window (an epoch of 1,000 batches gave it the same one)."""
    from mobjaverse.torch_data import epoch_draws
    from topocap_model import registry
    from topocap_model.train import endless_batches

    mcfg, tcfg = load_config(_config(tmp_path, 2))
    loader = registry.get("cvae").loader(data, tcfg, mcfg, "train", 0)
    assert len(loader.sampler) == epoch_draws(len(loader.dataset), tcfg.batch_size) <= len(loader.dataset)
    starts: dict[str, set[int]] = {}
    stream = endless_batches(loader)
    for _ in range(40):
        b = next(stream)
        for cid, s in zip(b["clip_id"], b["start"].tolist(), strict=True):
            starts.setdefault(cid, set()).add(s)
    assert starts and all(len(v) > 1 for v in starts.values())


def test_cut_into_windows_keeps_the_evaluated_window_of_held_out_clips(data, tmp_path):
    import numpy as np

    from experiments.synthetic_data import cut_into_windows
    from mobjaverse.records import row_to_clip

    def clips(root):
        r = ShardReader(root, "clips", cache_dir=None)
        return {c.clip_id: c for c in (row_to_clip(r.row(i)) for i in range(len(r)))}

    src = clips(data)
    n = cut_into_windows(data, tmp_path / "w", 5)
    out = clips(tmp_path / "w")
    assert n == len(out)
    for cid, c in src.items():
        held_out = c.meta["split"] != "train"
        expected = 1 if held_out else c.motion.num_frames // 5
        pieces = [out[f"{cid}-w{k:03d}"] for k in range(expected)]
        assert f"{cid}-w{expected:03d}" not in out
        for k, p in enumerate(pieces):
            assert p.meta["split"] == c.meta["split"] and p.motion.num_frames == 5
            np.testing.assert_array_equal(p.motion.rotations, c.motion.rotations[5 * k : 5 * k + 5])
            np.testing.assert_array_equal(p.skeleton.rest_positions, c.skeleton.rest_positions)
    assert sum(1 if c.meta["split"] != "train" else c.motion.num_frames // 5 for c in src.values()) == n
    with pytest.raises(ValueError, match="positive"):
        cut_into_windows(data, tmp_path / "x", 0)


def test_more_clips_of_the_training_trees(data, tmp_path):
    import numpy as np

    from mobjaverse.records import row_to_clip
    from mobjaverse.synthetic.topologies import write_more_of_topologies

    def clips(root):
        r = ShardReader(root, "clips", cache_dir=None)
        return [row_to_clip(r.row(i)) for i in range(len(r))]

    src = clips(data)
    train_trees = {c.skeleton.topology_hash for c in src if c.meta["split"] == "train"}
    unseen_trees = {c.skeleton.topology_hash for c in src if c.meta["split"] == "val_unseen"}
    assert len(train_trees) == 2 and unseen_trees and not unseen_trees & train_trees
    n = write_more_of_topologies(data, tmp_path / "more", 3, frames=12, seed=5)
    more = clips(tmp_path / "more")
    assert n == len(more) == 3 * len(train_trees)
    assert {c.skeleton.topology_hash for c in more} == train_trees  # no held-out tree leaks into training
    assert all(c.meta["split"] == "train" and c.motion.num_frames == 12 for c in more)
    write_more_of_topologies(data, tmp_path / "long", 1, seed=5)
    assert {c.motion.num_frames for c in clips(tmp_path / "long")} == {16}  # as long as the source's clips
    assert not {c.clip_id for c in more} & {c.clip_id for c in src}
    same_tree = [c for c in more if c.skeleton.topology_hash == more[0].skeleton.topology_hash]
    assert not np.allclose(same_tree[0].skeleton.rest_positions, same_tree[1].skeleton.rest_positions)  # drawn afresh
    write_more_of_topologies(data, tmp_path / "again", 3, frames=12, seed=5)
    again = clips(tmp_path / "again")
    np.testing.assert_array_equal(again[0].motion.rotations, more[0].motion.rotations)  # reproducible from the seed
    with pytest.raises(ValueError, match="positive"):
        write_more_of_topologies(data, tmp_path / "x", 0)

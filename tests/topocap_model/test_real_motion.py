"""Evaluation of every clip, per clip group and per clip; the input's root motion passing through the CVAE;
real rigs held out by rig (``experiments.real_motion``). Through the ``topocap`` command at smoke size."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from mobjaverse import synthetic
from mobjaverse.data import Motion
from mobjaverse.records import clip_to_row, row_to_clip
from mobjaverse.shards import ShardReader, ShardWriter
from mobjaverse.synthetic.topologies import write_dataset
from tests.conftest import ASSETS
from topocap_model import rotations as R
from topocap_model.baselines import BASELINES
from topocap_model.cli import main

torch.set_num_threads(1)

CONFIG = """
model:
  preset: smoke
train:
  steps: {steps}
  batch_size: 2
  window: 8
  warmup: 1
  lr: {lr}
  log_every: 1
  ckpt_every: 100
"""


def _train(data, tmp_path, *overrides, steps=2, lr=1e-3, name="run"):
    cfg = tmp_path / f"{name}.yaml"
    cfg.write_text(CONFIG.format(steps=steps, lr=f"{lr:.1e}"))
    run = tmp_path / name
    assert (
        main(["train", "cvae", "--data", str(data), "--config", str(cfg), "--out", str(run), "--quiet", *overrides])
        == 0
    )
    return run / "final.pt"


def _eval_json(capsys, *args):
    capsys.readouterr()
    assert main(["eval", "cvae", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("rm") / "data"
    write_dataset(root, clips_per_topology=2, frames=12, seen=((2, 3, 2, 0, 1),), unseen=((0, 4, 0, 0, 1),))
    return root


def _ingest(names: list[str], out):
    """``mobjaverse ingest`` of the shared assets ``names`` (paths under the assets folder) into ``out``."""
    files = [str(ASSETS / n) for n in names]
    subprocess.run(
        [sys.executable, "-m", "mobjaverse.cli", "ingest", *files, "--out", str(out), "--workers", "1", "-q"],
        check=True,
        timeout=300,
    )
    return out


@pytest.fixture(scope="module")
def human_and_fox(tmp_path_factory):
    """The CMU human mocap BVH and the Fox, ingested once for the tests that only read them."""
    if not ASSETS.is_dir():
        pytest.skip(f"real assets folder {ASSETS} is absent")
    return _ingest(["bvh/01_01.bvh", "gltf/Fox.glb"], tmp_path_factory.mktemp("real") / "ingested")


def test_eval_split_all_groups_and_per_clip(data, tmp_path, capsys):
    ckpt = _train(data, tmp_path)
    n = len(ShardReader(data, "clips"))
    per_clip = tmp_path / "clips.csv"
    rows = _eval_json(
        capsys,
        "--data",
        str(data),
        "--checkpoint",
        str(ckpt),
        "--split",
        "all",
        "--groups",
        "--per-clip",
        str(per_clip),
    )
    means = [r for r in rows if "group" not in r]
    assert [(r["split"], r["model"], r["clips"]) for r in means] == [
        ("all", m, n) for m in ("cvae", *BASELINES)
    ]  # every clip, whatever its split
    groups = [r for r in rows if "group" in r]
    assert {r["group"] for r in groups} == {"generated"} and all(r["clips"] == n for r in groups)
    clips = list(csv.DictReader(open(per_clip)))
    assert len(clips) == (1 + len(BASELINES)) * n and {c["group"] for c in clips} == {"generated"}
    assert {c["clip_id"] for c in clips} == set(ShardReader(data, "clips").read_column("clip_id").to_pylist())
    for m in means:  # the per-clip rows average to the table's row
        mine = [float(c["mpjpe"]) for c in clips if c["model"] == m["model"]]
        assert np.mean(mine) == pytest.approx(m["mpjpe"], rel=1e-5)
    assert all(c["asset_id"] and c["rig_hash"] for c in clips)


def test_unknown_split_is_still_an_error(data, tmp_path, capsys):
    ckpt = _train(data, tmp_path)
    assert main(["eval", "cvae", "--data", str(data), "--checkpoint", str(ckpt), "--split", "nope"]) != 0
    assert "nope" in capsys.readouterr().err


def _travelling(root, n=4, frames=16):
    """Clips whose only motion is the root travelling (two rest lengths along +X over the clip)."""
    with ShardWriter(root, "clips", prefix="t") as w:
        for i in range(n):
            clip = synthetic.make_clip(i, num_joints=6 + i, num_frames=frames, seed=1)
            m = clip.motion
            rot = np.zeros_like(m.rotations)
            rot[..., 0] = 1
            off = np.zeros_like(m.offsets)
            ext = float(np.ptp(clip.skeleton.rest_positions, axis=0).max())
            world = np.zeros((frames, 3), np.float32)
            world[:, 0] = np.linspace(0, 2 * ext, frames)  # along +X, level with the ground
            q = torch.as_tensor(np.array(clip.skeleton.rest_rotations[0], np.float32))
            off[:, 0] = R.rotate(R.conj(q)[None], torch.as_tensor(world)).numpy()  # in the root's rest frame
            w.write(
                clip_to_row(
                    clip.replace(motion=Motion(m.fps, rot, off), meta_update={"split": ("train", "val_seen")[i % 2]})
                )
            )
    return root


def test_root_trajectory_passes_through(tmp_path, capsys):
    data = _travelling(tmp_path / "travel")
    ckpt = _train(data, tmp_path, "train.balanced=false", steps=1, lr=1e-9, name="through")
    rows = {
        r["model"]: r for r in _eval_json(capsys, "--data", str(data), "--checkpoint", str(ckpt), "--window", "16")
    }
    held = rows["first frame held"]
    assert held["mpjpe"] > 10  # the clips travel
    assert rows["cvae"]["mpjpe"] < 0.02 * held["mpjpe"] and rows["cvae"]["travel"] < 0.02 * held["travel"]
    # the decoded root (no root head): a nearly untrained model stays where the clip starts
    ckpt = _train(data, tmp_path, "model.root_motion=decoded", steps=1, lr=1e-9, name="decoded")
    rows = {
        r["model"]: r for r in _eval_json(capsys, "--data", str(data), "--checkpoint", str(ckpt), "--window", "16")
    }
    assert rows["cvae"]["travel"] == pytest.approx(rows["rest pose"]["travel"], rel=1e-3)


def test_bad_root_motion_names_the_choices(tmp_path, capsys):
    data = _travelling(tmp_path / "travel", n=2, frames=8)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CONFIG.format(steps=1, lr=1e-3))
    rc = main(
        [
            "train",
            "cvae",
            "--data",
            str(data),
            "--config",
            str(cfg),
            "--out",
            str(tmp_path / "r"),
            "--quiet",
            "model.root_motion=sideways",
        ]
    )
    assert rc != 0 and "root_motion" in capsys.readouterr().err


def test_retarget_carries_the_source_trajectory(tmp_path, capsys):
    data = _travelling(tmp_path / "travel", n=2, frames=16)
    ckpt = _train(data, tmp_path, steps=1, lr=1e-9, name="rt")
    out = tmp_path / "rt_out"
    assert (
        main(
            [
                "retarget",
                "--checkpoint",
                str(ckpt),
                "--data",
                str(data),
                "--source",
                "0",
                "--target",
                "1",
                "--out",
                str(out),
                "--units",
                "standardised",
            ]
        )
        == 0
    )
    got = row_to_clip(ShardReader(out, "clips").row(0))
    travel = np.linalg.norm(got.motion.offsets[-1, 0] - got.motion.offsets[0, 0])
    ext = float(np.ptp(got.skeleton.rest_positions, axis=0).max())
    assert travel == pytest.approx(2 * ext, rel=0.05)  # two of the target's rest lengths


def test_real_rigs_held_out_by_rig(human_and_fox, tmp_path, capsys):
    ingested = human_and_fox
    from experiments.real_motion import fold_dataset, real_rigs

    rigs = real_rigs(ingested)
    assert len(rigs) == 2
    folded = tmp_path / "folded"
    fold_dataset(ingested, folded, folds=2, fold=0)
    ckpt = _train(folded, tmp_path, steps=1)
    per_clip = tmp_path / "clips.csv"
    rows = _eval_json(
        capsys,
        "--data",
        str(folded),
        "--checkpoint",
        str(ckpt),
        "--split",
        "val_unseen",
        "--groups",
        "--per-clip",
        str(per_clip),
        "--window",
        "16",
    )
    clips = list(csv.DictReader(open(per_clip)))
    assert clips and {c["rig_hash"] for c in clips} == {rigs[0]}  # only the held-out rig is evaluated
    assert {r["group"] for r in rows if "group" in r} <= {"humans", "animals", "robots/props"}


@pytest.mark.skipif(not ASSETS.is_dir(), reason=f"real assets folder {ASSETS} is absent")
def test_cpu_recipe_on_real_rigs_folded_by_rig(tmp_path, capsys):
    """The recipe on real rigs (three ingested files) held out by rig, with generated creatures added."""
    ingested = _ingest(["bvh/01_01.bvh", "gltf/Fox.glb", "gltf/greenman.glb"], tmp_path / "ingested")
    from experiments import cpu_recipe
    from experiments.real_motion import real_rigs, summarise

    runs = []
    for fold in range(3):
        data, out = tmp_path / f"data{fold}", tmp_path / f"out{fold}"
        args = [*("--data", str(data), "--out", str(out), "--curated", str(ingested), "--folds", "3")]
        args += [*("--fold", str(fold), "--clips-per-topology", "1", "--minutes", "5", "--windows", "8,16")]
        args += ["train.steps=2", "batch_size=2", "window=8"]
        assert cpu_recipe.main(args) == 0
        runs.append(out)
        clips = list(csv.DictReader(open(out / "per_clip.csv")))
        held = {c["rig_hash"] for c in clips if c["split"] == "val_unseen" and c["group"] != "generated"}
        assert held == {real_rigs(ingested)[fold]}  # each fold holds out its own rig
        assert {c["window"] for c in clips} == {"8", "16"}
        motion = (out / "motion.md").read_text()
        assert "| generated |" in motion and "travel in 16 frames" in motion
    capsys.readouterr()
    table = summarise(runs)
    assert "Window 8:" in table and "Window 16:" in table
    line = next(x for x in table.splitlines() if x.startswith("| real rigs, all | first frame held |"))
    n_real = len(ShardReader(ingested, "clips"))
    assert int(line.split("|")[3]) == n_real  # every real clip held out once over the folds


def test_retarget_human_mocap_onto_the_fox_moves_and_keeps_feet_above_ground(human_and_fox, tmp_path):
    ingested = human_and_fox
    from experiments.real_motion import motion_summary

    reader = ShardReader(ingested, "clips", columns=["clip_id", "source_format"])
    ids, fmts = reader.read_column("clip_id").to_pylist(), reader.read_column("source_format").to_pylist()
    human = next(c for c, f in zip(ids, fmts, strict=True) if f == "bvh")
    fox = next(c for c, f in zip(ids, fmts, strict=True) if f != "bvh")
    ckpt = _train(ingested, tmp_path, steps=2)
    out = tmp_path / "fox"
    args = ["retarget", "--checkpoint", str(ckpt), "--data", str(ingested), "--source", human, "--target", fox]
    assert main([*args, "--out", str(out), "--units", "standardised"]) == 0
    got = motion_summary(row_to_clip(ShardReader(out, "clips").row(0)))
    ext = float(np.ptp(row_to_clip(ShardReader(out, "clips").row(0)).skeleton.rest_positions, axis=0).max())
    assert got["travel_m"] > 0.5 * ext  # the human walks: the Fox travels, several of its sizes over the clip
    assert got["lowest_below_ground_m"] <= 1e-4 * ext and got["frames_below_ground"] == 0.0

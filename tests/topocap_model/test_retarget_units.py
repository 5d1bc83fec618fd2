"""``topocap retarget --units``: the files land where the target rig's source had it, or as stored."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse.readers.bvh import read_bvh
from mobjaverse.readers.gltf import read_gltf
from mobjaverse.rig import unstandardise
from mobjaverse.shards import ShardReader
from mobjaverse.writers.bvh import write_bvh
from tests.interface_helpers import assert_valid_gltf

torch = pytest.importorskip("torch")

CONFIG = """
model:
  preset: smoke
train:
  steps: 2
  batch_size: 2
  window: 8
  warmup: 1
  log_every: 1
  ckpt_every: 2
"""


def test_retarget_units(curated_small, tmp_path):
    from topocap_model.cli import main

    torch.set_num_threads(1)
    (tmp_path / "c.yaml").write_text(CONFIG)
    run = tmp_path / "run"
    args = ["train", "cvae", "--data", str(curated_small), "--config", str(tmp_path / "c.yaml"), "--out", str(run)]
    assert main([*args, "--quiet"]) == 0
    reader = ShardReader(curated_small)
    outs = {}
    for units in ("source", "standardised"):
        out = tmp_path / units
        rt = ["retarget", "--checkpoint", str(run / "final.pt"), "--data", str(curated_small), "--source", "0"]
        assert main([*rt, "--target", "3", "--out", str(out), "--units", units]) == 0
        outs[units] = out
    decoded = ShardReader(outs["source"], "clips").clip(0)  # the shard holds the clip as decoded (stored space)
    assert decoded.meta.get("standardise") == reader.clip(3).meta["standardise"]
    t = np.arange(decoded.motion.num_frames) / decoded.motion.fps
    for units, want in (("standardised", decoded), ("source", unstandardise(decoded))):
        order = write_bvh(want, tmp_path / f"ref_{units}.bvh")
        back = read_bvh(outs[units] / "retarget.bvh", sample_times=t).clips[0]
        extent = want.skeleton.extent()
        np.testing.assert_allclose(back.world()[1], want.world()[1][:, order], atol=1e-4 * extent)
        assert_valid_gltf(outs[units] / "retarget.glb")
        glb = read_gltf(outs[units] / "retarget.glb", sample_times=t)
        np.testing.assert_allclose(glb.clips[0].world()[1], want.world()[1], atol=1e-4 * extent)
    a = read_bvh(outs["source"] / "retarget.bvh", sample_times=t).clips[0].world()[1]
    b = read_bvh(outs["standardised"] / "retarget.bvh", sample_times=t).clips[0].world()[1]
    assert np.abs(a - b).max() > 1e-2  # the two spaces differ: the test can fail
    with pytest.raises(SystemExit):  # argparse refuses an unknown space
        main([*rt, "--target", "3", "--out", str(tmp_path / "x"), "--units", "bogus"])

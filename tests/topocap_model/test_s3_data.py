"""``topocap train`` and ``topocap eval`` read a dataset on object storage (``--data s3://...``), through the
command line, against a real S3 protocol server (moto) on 127.0.0.1."""

from __future__ import annotations

import json
import subprocess
import sys

from mobjaverse.synthetic.topologies import write_dataset
from tests import s3_server

s3 = s3_server.s3  # fixture: a moto S3 server on 127.0.0.1
private_cache = s3_server.private_cache

CONFIG = "model:\n  preset: smoke\ntrain:\n  steps: 3\n  batch_size: 2\n  window: 8\n  warmup: 1\n  ema: 0.9\n"


def _topocap(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "topocap_model.cli", *args], capture_output=True, text=True, timeout=600
    )


def test_train_and_eval_read_a_dataset_on_s3(s3, private_cache, tmp_path):
    local = tmp_path / "data"
    write_dataset(local, clips_per_topology=2, frames=12, seen=((2, 3, 2, 0, 1),), unseen=((0, 4, 0, 0, 1),))
    s3.put(str(local), "mjv-in/topocap/data", recursive=True)
    url = "s3://mjv-in/topocap/data"
    config = tmp_path / "c.yaml"
    config.write_text(CONFIG)
    run = tmp_path / "run"
    t = _topocap(
        "train", "cvae", "--data", url, "--config", str(config), "--out", str(run), "--quiet", "--threads", "1"
    )
    assert t.returncode == 0, t.stderr
    assert (run / "model.safetensors").is_file()
    remote = json.loads(_topocap("eval", "cvae", "--data", url, "--checkpoint", str(run), "--json").stdout)
    local_rows = json.loads(_topocap("eval", "cvae", "--data", str(local), "--checkpoint", str(run), "--json").stdout)
    assert remote == local_rows  # the same clips, the same numbers
    assert {r["split"] for r in remote} == {"val_seen", "val_unseen"}


def test_a_missing_dataset_on_s3_is_one_line(s3, private_cache, tmp_path):
    r = _topocap("train", "cvae", "--data", "s3://mjv-in/no/such/data", "--out", str(tmp_path / "run"))
    assert r.returncode == 2
    assert r.stderr.startswith("topocap: error:") and "s3://mjv-in/no/such/data" in r.stderr
    assert "Traceback" not in r.stderr

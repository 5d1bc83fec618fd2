"""Training throughput of the Graph CVAE at the smoke config on the CPU (samples per second).

    python benchmarks/bench_train.py [--steps 30 --threads 1 --config smoke]

Writes a small generated shard folder to a temporary directory, trains with the packaged config for
``--warmup + --steps`` steps through the real loop (data loading, forward, backward, AdamW, EMA) and
reports samples/s over the steps after the warm-up.
"""

from __future__ import annotations

import argparse
import csv
import logging
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from topocap_model.cvae import GraphCVAE
from topocap_model.experiments.synthetic_data import write_dataset
from topocap_model.train import load_config, train


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", default="smoke", help="packaged config name or YAML path")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    a, _ = ap.parse_known_args(argv)  # run_all passes its extra arguments to every benchmark
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(a.threads)
    cfg_path = Path(a.config)
    if not cfg_path.is_file():
        cfg_path = Path(__file__).resolve().parents[1] / "topocap_model" / "configs" / f"{a.config}.yaml"
    mcfg, tcfg = load_config(cfg_path)
    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "data", clips_per_topology=6, frames=64)
        tcfg = replace(tcfg, steps=a.warmup + a.steps, log_every=1, ckpt_every=10**9, max_minutes=None)
        t0 = time.perf_counter()
        train(data, mcfg, tcfg, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - t0
        rows = list(csv.DictReader(open(Path(tmp) / "run" / "log.csv")))
    timed = rows[a.warmup :]
    elapsed = float(timed[-1]["elapsed_s"]) - float(rows[a.warmup - 1]["elapsed_s"])
    samples = len(timed) * tcfg.batch_size
    params = sum(p.numel() for p in GraphCVAE(mcfg).parameters())
    print(
        f"config {a.config}: {params / 1e3:.1f}k parameters, batch {tcfg.batch_size} x window {tcfg.window}, "
        f"{a.threads} thread(s)"
    )
    ms = elapsed / len(timed) * 1e3
    print(
        f"train: {samples / elapsed:.1f} samples/s ({ms:.0f} ms/step over {len(timed)} steps; "
        f"wall {wall:.1f} s incl. start-up and checkpoints)"
    )


if __name__ == "__main__":
    main()

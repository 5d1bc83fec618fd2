"""The paper's Table 3 at CPU scale: the full CVAE and its three ablations, trained for the same budget each.

    python -m experiments.ablation --data DIR --minutes 3 [--out runs/ablation] [--generate]

Each variant starts from the same config (``--config``, default the packaged ``small``) with one switch
flipped: ``global_first=False`` (w/o absolute decoding), ``temporal_attention=False``, ``velocity_loss=False``.
Every variant gets the same wall-clock budget (``--minutes``; ``--steps`` caps the steps too) and the same
seed; all four are evaluated on ``val_seen`` and ``val_unseen`` and a Markdown table goes to
``OUT/results.md``. With ``--generate`` the data folder is first filled with generated clips of several
topologies (:mod:`experiments.synthetic_data`).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import replace
from pathlib import Path

import torch

from topocap_model.checkpoint import load_model
from topocap_model.evaluate import COLUMNS, MM_COLUMNS, available_splits, evaluate
from topocap_model.train import load_config, train

from . import cli_common

VARIANTS = {
    "full": {},
    "w/o absolute decoding": {"global_first": False},
    "w/o temporal attention": {"temporal_attention": False},
    "w/o velocity loss": {"velocity_loss": False},
}

log = logging.getLogger(__name__)


def run(
    data: Path,
    out: Path,
    minutes: float,
    steps: int | None,
    config: Path,
    seed: int = 0,
    variants: list[str] | None = None,
) -> str:
    mcfg, tcfg = load_config(config)
    tcfg = replace(tcfg, max_minutes=minutes, seed=seed, **({"steps": steps} if steps else {}))
    splits = available_splits(data)
    results = []
    for name, switch in VARIANTS.items():
        if variants and name not in variants:
            continue
        slug = name.replace("/", "").replace(" ", "_")
        t0 = time.perf_counter()
        torch.manual_seed(seed)
        final = train(data, replace(mcfg, **switch), tcfg, out / slug, progress=False)
        model, state = load_model(final)
        for split in splits:
            r = evaluate(model, data, split, window=tcfg.window)
            results.append({"variant": name, "steps": state["step"], "minutes": (time.perf_counter() - t0) / 60, **r})
        log.info("%s: %d steps", name, state["step"])
    from topocap_model import baselines

    for name in baselines.BASELINES:  # the trivial predictors on the same windows, for reading the numbers
        for split in splits:
            results.append({"variant": name, "steps": 0, **baselines.evaluate(name, data, split, window=tcfg.window)})
    (out / "results.json").write_text(json.dumps(results, indent=1))
    table = format_results(results, splits)
    (out / "results.md").write_text(table + "\n")
    return table


def format_results(results: list[dict], splits: list) -> str:
    head = "| variant | steps | " + " | ".join(f"{s} {h}" for s in splits for h, _ in COLUMNS) + " |"
    sep = "|" + "---|" * (2 + len(splits) * len(COLUMNS))
    lines = [head, sep]
    from topocap_model.baselines import BASELINES

    for name in [*VARIANTS, *BASELINES]:
        rows = {r["split"]: r for r in results if r["variant"] == name}
        if not rows:
            continue
        first = next(iter(rows.values()))
        cells = []
        for s in splits:
            r = rows.get(s or "all")
            for _, k in COLUMNS:
                cells.append("-" if r is None else (f"{r[k]:.1f}" if k in MM_COLUMNS else f"{r[k]:.3f}"))
        lines.append(f"| {name} | {first['steps']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def copy_clips(curated: Path, data: Path, prefix: str) -> int:
    """Copy the clip shards of a curated folder into ``data/clips`` (renamed, so several folders can join)."""
    import shutil

    from mobjaverse.shards import shard_files

    files = shard_files(curated, "clips")
    if not files:
        raise FileNotFoundError(f"{curated} holds no clips/ shards: run the curation pipeline first")
    (data / "clips").mkdir(parents=True, exist_ok=True)
    for f in files:
        shutil.copy2(f, data / "clips" / f"{prefix}-{f.name}")
    return len(files)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("runs/ablation"))
    p.add_argument("--minutes", type=float, default=3.0, help="training budget per variant")
    p.add_argument("--steps", type=int, default=None, help="step cap per variant")
    p.add_argument("--config", type=Path, default=cli_common.PACKAGED / "small.yaml")
    p.add_argument("--generate", action="store_true", help="write generated clips into --data first")
    p.add_argument("--clips-per-topology", type=int, default=12)
    p.add_argument(
        "--real-assets", type=Path, default=None, help="with --generate: also add windows of these real clips"
    )
    p.add_argument(
        "--curated",
        type=Path,
        action="append",
        default=[],
        help="a curated folder whose clips (with their split column) join --data",
    )
    p.add_argument(
        "--variant",
        action="append",
        choices=list(VARIANTS),
        default=None,
        help="run only these variants (repeatable), e.g. to spread them over machines",
    )
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if a.generate:
        from .synthetic_data import write_dataset

        write_dataset(
            a.data, clips_per_topology=a.clips_per_topology, frames=64, seed=a.seed, real_assets=a.real_assets
        )
    for k, folder in enumerate(a.curated):
        copy_clips(folder, a.data, prefix=f"curated{k}")
    a.out.mkdir(parents=True, exist_ok=True)
    print(run(a.data, a.out, a.minutes, a.steps, a.config, a.seed, a.variant))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

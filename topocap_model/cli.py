"""``topocap``: train and evaluate the stage-I Graph CVAE, and retarget clips between skeletons.

topocap train cvae --data DIR --config CONFIG [--out RUN] [--resume] [--steps N] [--minutes M]
topocap eval cvae --data DIR --checkpoint CKPT [--split S ...] [--window W]
topocap retarget --checkpoint CKPT --source CLIP --target RIG --out OUT [--data DIR] [--target-data DIR]
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path

from mobjaverse import cliutil

log = logging.getLogger("topocap")


def _config_path(name: str) -> Path:
    """A config file path, or the name of a packaged config (``smoke``, ``small``, ...)."""
    p = Path(name)
    if p.is_file():
        return p
    packaged = Path(__file__).parent / "configs" / f"{name.removesuffix('.yaml')}.yaml"
    if packaged.is_file():
        return packaged
    raise cliutil.UserError(f"config {name!r} is neither a file nor a packaged config")


def _train(a) -> int:
    from .train import load_config, train

    cliutil.dataset_dir(a.data)
    mcfg, tcfg = load_config(_config_path(a.config))
    if a.steps is not None:
        tcfg = replace(tcfg, steps=a.steps)
    if a.minutes is not None:
        tcfg = replace(tcfg, max_minutes=a.minutes)
    final = train(a.data, mcfg, tcfg, a.out, resume=a.resume, device=a.device, progress=not a.quiet)
    print(f"checkpoint: {final}")
    return 0


def _eval(a) -> int:
    from .checkpoint import load_model
    from .evaluate import available_splits, evaluate, format_table

    model, state = load_model(a.checkpoint, use_ema=not a.no_ema, map_location=a.device)
    model.to(a.device)
    cliutil.dataset_dir(a.data)
    present = available_splits(a.data)
    splits = a.split or present
    if not splits:
        raise cliutil.UserError(f"{a.data} has no val_seen/val_unseen clips; pass --split")
    _check_splits(a.data, a.split)
    window = None if a.window == 0 else (a.window or state["train_config"].get("window", 64))
    rows = []
    for s in splits:
        rows.append(evaluate(model, a.data, s, window=window, batch_size=a.batch_size, device=a.device))
        if not a.no_baselines:
            from . import baselines

            rows += [baselines.evaluate(b, a.data, s, window=window, batch_size=a.batch_size)
                     for b in baselines.BASELINES]  # fmt: skip
    if a.json:
        cliutil.print_json(rows)
        return 0
    print(format_table(rows))
    return 0


def _retarget(a) -> int:
    from mobjaverse.writers.export import clip_asset

    from .checkpoint import load_model
    from .retarget import find_clip, retarget, write_outputs

    if a.data is None and a.target_data is None:
        raise cliutil.UserError("retarget: give --data (and optionally --target-data)")
    for d in (a.data, a.target_data):
        if d is not None:
            cliutil.dataset_dir(d)
    model, _ = load_model(a.checkpoint, map_location="cpu")
    source = find_clip(a.data or a.target_data, a.source)
    target = find_clip(a.target_data or a.data, a.target)
    clip = retarget(model, source, target)
    paths = write_outputs(clip, a.out, asset=clip_asset(a.target_data or a.data, target))
    print(f"retargeted {source.clip_id} ({source.skeleton.num_joints} joints) onto {target.clip_id} "
          f"({target.skeleton.num_joints} joints): " + ", ".join(f"{k}={v}" for k, v in paths.items()))  # fmt: skip
    return 0


def _check_splits(data, wanted: list[str] | None) -> None:
    """An unknown ``--split`` is a user error naming the splits the clip table holds."""
    if not wanted:
        return
    from mobjaverse.shards import ShardReader

    have = {s for s in ShardReader(data, "clips", columns=["split"]).read_column("split").to_pylist() if s}
    unknown = [s for s in wanted if s not in have]
    if unknown:
        raise cliutil.UserError(f"unknown split(s) {unknown}: {data} has {sorted(have) or 'no splits'}")


def build_parser() -> argparse.ArgumentParser:
    p = cliutil.Parser(prog="topocap", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    cliutil.add_version(p)
    cliutil.add_verbosity(p, top=True)
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a model")
    t.add_argument("model", choices=["cvae"])
    t.add_argument("--data", required=True, help="curated shard folder (clips/*.parquet)")
    t.add_argument("--config", required=True, help="YAML config file or packaged name (smoke, small, ...)")
    t.add_argument("--out", default="runs/cvae", help="run folder (checkpoints, log.csv)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.add_argument("--steps", type=cliutil.positive_int, help="override train.steps")
    t.add_argument("--minutes", type=cliutil.positive_float, help="override train.max_minutes")
    t.add_argument("--device", default=None)
    cliutil.add_verbosity(t)
    t.set_defaults(func=_train)
    e = sub.add_parser("eval", help="evaluate a checkpoint per split")
    e.add_argument("model", choices=["cvae"])
    e.add_argument("--data", required=True)
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--split", action="append", help="split(s) to evaluate (default val_seen, val_unseen)")
    e.add_argument(
        "--window", type=int, default=None, help="frames per clip (default: the training window; 0: whole clips)"
    )
    e.add_argument("--batch-size", type=cliutil.positive_int, default=16)
    e.add_argument("--no-ema", action="store_true", help="use the raw weights, not the EMA")
    e.add_argument("--no-baselines", action="store_true", help="omit the rest-pose and first-frame-held rows")
    e.add_argument("--device", default="cpu")
    cliutil.add_json(e)
    cliutil.add_verbosity(e)
    e.set_defaults(func=_eval)
    r = sub.add_parser("retarget", help="decode a clip's motion on another skeleton")
    r.add_argument("--checkpoint", required=True)
    r.add_argument("--source", required=True, help="source clip id or position in --data")
    r.add_argument("--target", required=True, help="target rig: clip id or position in --target-data (or --data)")
    r.add_argument("--out", required=True, help="output folder (clips/ shard, retarget.bvh, retarget.glb)")
    r.add_argument("--data", help="shard folder of the source (and target) clips")
    r.add_argument("--target-data", help="shard folder of the target rig, when different")
    cliutil.add_verbosity(r)
    r.set_defaults(func=_retarget)
    return p


def main(argv: list[str] | None = None) -> int:
    return cliutil.run("topocap", build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())

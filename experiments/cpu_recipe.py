"""The CPU recipe's results: train the CVAE with ``configs/cpu_recipe.yaml`` and evaluate it per split against
the baselines (the README's stage I table "at CPU scale").

    python -m experiments.cpu_recipe --data DIR [--generate] [--minutes 30] [--out runs/cpu_recipe]
                                                   [--config cpu_recipe|real_motion|cpu_recipe_wide_latent|PATH.yaml]
                                                   [--curated CURATED --folds 3 --fold 0 --travel 0.1]
                                                   [--windows 16,32]

``--curated`` makes an empty ``DIR`` from a curated folder of real assets (the builder's output, e.g. the
demo's ``demo_out/curated``): its rigs folded by rig hash, the rigs of ``--fold`` held out (``val_unseen``) and
the others trained on, plus the generated creatures as an addition with their root travel scaled by
``--travel`` (:func:`.real_motion.fold_dataset`), trained with ``configs/real_motion.yaml`` unless ``--config``
says otherwise (the CPU recipe decoding from the input's first frame). The table then has one row per clip group
(real humans, animals, robots/props of the held-out rigs, then the generated clips), and ``OUT/motion.md`` the
real and generated clips' speeds and travel side by side, ``OUT/per_clip.csv`` every clip's numbers.

``--generate`` first fills an empty ``DIR`` with the generated clips the README's tables use (7 creature
topologies, 5 seen and 2 unseen, 12 clips of 64 frames each; :mod:`.synthetic_data`). The training budget is
``--minutes`` of the training process's CPU time (``train.clock=cpu``), so a shared machine gives the same
number of steps per minute as an idle one (within its speed). A finished run is not retrained (delete
``OUT/cvae`` to retrain). ``OUT/results.md`` holds the table, ``OUT/results.json`` the rows and the run's steps
and CPU minutes. The same command runs unchanged on a GPU machine (the training loop picks CUDA).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch

from topocap_model.evaluate import available_splits, evaluate, format_table

from . import cli_common

log = logging.getLogger(__name__)
CONFIG = cli_common.CONFIGS / "cpu_recipe.yaml"
config_path = cli_common.config_path


def run(
    data: Path,
    out: Path,
    minutes: float,
    seed: int = 0,
    window: int | None = None,
    overrides: list[str] | None = None,
    config: str | Path = CONFIG,
    windows: list[int] | None = None,
    groups: bool = False,
) -> str:
    """Train (unless ``OUT/cvae`` is finished), evaluate at each of ``windows`` (default: ``window``, else the
    training window; ``groups``: rows per clip group and ``OUT/per_clip.csv``), write ``OUT/results.md`` and
    return its text."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    ov = [f"train.max_minutes={minutes}", "train.clock=cpu", f"train.seed={seed}", *(overrides or [])]
    model, meta = cli_common.train_once(data, config_path(config), "cvae", ov, out / "cvae")
    windows = windows or [int(window or meta["train_config"]["window"])]
    state = torch.load(out / "cvae" / "final.pt", map_location="cpu", weights_only=True)
    info = {
        "steps": int(meta["step"]),
        "cpu_minutes": float(state.get("elapsed_s", 0.0)) / 60,
        "window": windows[0],
        "windows": windows,
    }
    text = f"CVAE `{config_path(config).stem}`: {info['steps']} steps in {info['cpu_minutes']:.1f} CPU-minutes.\n"
    rows, clips = [], []
    for w in windows:
        got = [
            {**r, "window": w}
            for s in available_splits(data)
            for r in evaluate(model, data, s, window=w, baselines=True, groups=groups, per_clip=groups)
        ]
        mean = [r for r in got if "clip_id" not in r and (not groups or "group" in r)]
        rows += mean
        clips += [r for r in got if "clip_id" in r]
        text += f"\nFirst {w} frames of every held-out clip:\n\n{format_table(mean)}\n"
    if clips:
        _write_csv(out / "per_clip.csv", clips)
    return cli_common.write_results(out, {"rows": rows, **info}, text)


def _write_csv(path: Path, rows: list[dict]) -> None:
    import csv

    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        w.writeheader()
        w.writerows(rows)


def prepare_curated(a) -> None:
    """Fill an empty ``--data`` from ``--curated`` (rigs folded, generated creatures added) and write
    ``OUT/motion.md``: the real and generated clips' motion statistics."""
    from .real_motion import fold_dataset, format_stats, motion_stats

    if not (a.data / "clips").is_dir():
        gen = dict(clips_per_topology=a.clips_per_topology, frames=64, seed=a.seed, travel=a.travel)
        fold_dataset(a.curated, a.data, a.folds, a.fold, generated=gen)
    a.out.mkdir(parents=True, exist_ok=True)
    text = "\n\n".join(f"Window {w}:\n\n{format_stats(motion_stats(a.data, w), w)}" for w in (16, 32))
    (a.out / "motion.md").write_text(text + "\n")
    print(text)


def main(argv: list[str] | None = None) -> int:
    p = cli_common.parser(__doc__, "runs/cpu_recipe", "config overrides (model.dim=64, lr=1e-3)")
    p.add_argument("--minutes", type=float, default=30.0, help="training budget in CPU-minutes")
    p.add_argument("--window", type=int, default=None, help="frames per evaluated clip (default: the training window)")
    p.add_argument(
        "--config", help="packaged config name or YAML path (default: real_motion with --curated, else cpu_recipe)"
    )
    p.add_argument("--windows", help="comma-separated windows to evaluate at (e.g. 16,32)")
    p.add_argument("--curated", type=Path, help="curated folder of real assets to make --data from (folded by rig)")
    p.add_argument("--folds", type=int, default=3, help="folds over the real rigs (with --curated)")
    p.add_argument("--fold", type=int, default=0, help="the fold held out (with --curated)")
    p.add_argument("--travel", type=float, default=0.1, help="generated clips' root travel scale (with --curated)")
    a = p.parse_args(argv)
    a.config = a.config or ("real_motion" if a.curated is not None else "cpu_recipe")
    cli_common.set_up(a)
    if a.curated is not None:
        prepare_curated(a)
    windows = [int(w) for w in a.windows.split(",")] if a.windows else None
    groups = a.curated is not None
    print(run(a.data, a.out, a.minutes, a.seed, a.window, a.overrides, a.config, windows, groups))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

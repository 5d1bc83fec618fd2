"""The CPU recipe's results: train the CVAE with ``configs/cpu_recipe.yaml`` and evaluate it per split against
the baselines (the README's stage I table "at CPU scale").

    python -m experiments.cpu_recipe --data DIR [--generate] [--minutes 30] [--out runs/cpu_recipe]
                                                   [--config cpu_recipe|cpu_recipe_wide_latent|PATH.yaml]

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
) -> str:
    """Train (unless ``OUT/cvae`` is finished), evaluate, write ``OUT/results.md`` and return its text."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    ov = [f"train.max_minutes={minutes}", "train.clock=cpu", f"train.seed={seed}", *(overrides or [])]
    model, meta = cli_common.train_once(data, config_path(config), "cvae", ov, out / "cvae")
    window = int(window or meta["train_config"]["window"])
    rows = [r for s in available_splits(data) for r in evaluate(model, data, s, window=window, baselines=True)]
    state = torch.load(out / "cvae" / "final.pt", map_location="cpu", weights_only=True)
    info = {"steps": int(meta["step"]), "cpu_minutes": float(state.get("elapsed_s", 0.0)) / 60, "window": window}
    text = (
        f"CVAE `{config_path(config).stem}`: {info['steps']} steps in {info['cpu_minutes']:.1f} CPU-minutes, "
        f"first {window} frames of every held-out clip:\n\n{format_table(rows)}\n"
    )
    return cli_common.write_results(out, {"rows": rows, **info}, text)


def main(argv: list[str] | None = None) -> int:
    p = cli_common.parser(__doc__, "runs/cpu_recipe", "config overrides (model.dim=64, lr=1e-3)")
    p.add_argument("--minutes", type=float, default=30.0, help="training budget in CPU-minutes")
    p.add_argument("--window", type=int, default=None, help="frames per evaluated clip (default: the training window)")
    p.add_argument("--config", default="cpu_recipe", help="packaged config name or YAML path")
    a = p.parse_args(argv)
    cli_common.set_up(a)
    print(run(a.data, a.out, a.minutes, a.seed, a.window, a.overrides, a.config))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

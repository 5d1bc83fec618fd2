"""What the experiment scripts share on the command line: data, output, generated data, threads, seed and
config overrides, and the set-up those options ask for."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from . import diagnostics  # noqa: F401 (registers model.encoder=joints)

#: the experiments' own configs; the model's packaged configs are in ``topocap_model/configs``
CONFIGS = Path(__file__).resolve().parent / "configs"
PACKAGED = Path(__file__).resolve().parents[1] / "topocap_model" / "configs"


def config_path(name: str | Path) -> Path:
    """A config's path from its name (``cpu_recipe``, ``small``: the experiments' configs, then the model's
    packaged ones), or the given YAML path."""
    p = Path(name)
    if p.is_file() or p.suffix in (".yaml", ".yml"):
        return p
    mine = CONFIGS / f"{name}.yaml"
    return mine if mine.is_file() else PACKAGED / f"{name}.yaml"


def parser(description: str | None, default_out: str, overrides_help: str) -> argparse.ArgumentParser:
    """An argument parser with the options every experiment takes (its own are added by the caller)."""
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path(default_out))
    p.add_argument("--generate", action="store_true", help="write generated clips into --data first (if empty)")
    p.add_argument("--clips-per-topology", type=int, default=12)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help=overrides_help)
    return p


def set_up(a: argparse.Namespace) -> None:
    """Logging, the torch thread count, and the generated data set when ``--generate`` asks and none is there."""
    import torch

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(a.threads)
    if a.generate and not (a.data / "clips").is_dir():
        from .synthetic_data import write_dataset

        write_dataset(a.data, clips_per_topology=a.clips_per_topology, frames=64, seed=a.seed)


def train_once(data: Path, config, kind: str, overrides: list[str], out: Path):
    """Train ``kind`` into ``out`` unless a finished model is there (a rerun evaluates it again); returns
    ``load_model(out)``."""
    from topocap_model.checkpoint import load_model
    from topocap_model.train import load_config, train

    if not (out / "model.safetensors").is_file():
        mcfg, tcfg = load_config(config, kind, overrides)
        train(data, mcfg, tcfg, out, progress=True)
    return load_model(out)


def write_results(out: Path, payload: dict, text: str) -> str:
    """``results.json`` and ``results.md`` in ``out``; returns the text."""
    import json

    (out / "results.json").write_text(json.dumps(payload, indent=1))
    (out / "results.md").write_text(text)
    return text

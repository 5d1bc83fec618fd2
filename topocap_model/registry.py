"""The model registry: name -> config class, size presets, builder, training step and data loader.

``topocap train|eval NAME`` and the checkpoints go through this table, so a second model needs one entry
here and nothing in the training loop. Every checkpoint stores the model's registry name and its config
(``asdict``), and :func:`topocap_model.checkpoint.load_model` rebuilds the model from them.

An entry's callables:

* ``build(cfg) -> nn.Module``: a fresh model.
* ``prepare(model, cfg, tcfg, data, split, device)``: once before training from scratch (not on resume),
  e.g. loading the frozen CVAE into the flow model or measuring latent statistics; may be None.
* ``step(net, batch, cfg) -> (loss, parts)``: forward and loss of one batch; ``parts`` maps names to floats.
* ``loader(data, tcfg, cfg, split, seed) -> DataLoader``: the training batches.
* ``compiled_step(tcfg, run_dir) -> step``: a compiled drop-in for ``step`` (``train.compile: true``); may be None.
* ``schedule(cfg, done) -> cfg``: the model config the step is given when ``done`` (in [0, 1]) of the training
  budget is used (:func:`topocap_model.training.optim.budget_fraction`), e.g. the flow model's keyframe warm-up;
  it returns ``cfg`` itself where nothing changes. May be None: the config as set throughout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class ModelSpec:
    name: str
    config_cls: type
    presets: dict[str, Callable[..., Any]]
    build: Callable[[Any], Any]
    step: Callable[[Any, dict, Any], tuple[Any, dict[str, float]]]
    loader: Callable[..., Any]
    prepare: Callable[..., None] | None = None
    default_preset: str = "smoke"
    compiled_step: Callable[..., Any] | None = None
    schedule: Callable[[Any, float], Any] | None = None


def _cvae_spec() -> ModelSpec:
    from .cvae import PRESETS, CVAEConfig, GraphCVAE
    from .losses import cvae_loss

    def step(net, batch, cfg):
        out = net(batch)
        return cvae_loss({k: (v.float() if hasattr(v, "float") else v) for k, v in out.items()}, batch, cfg)

    def loader(data, tcfg, cfg, split, seed):
        from mobjaverse.augment import MotionAugment
        from mobjaverse.torch_data import make_loader

        return make_loader(
            data,
            tcfg.batch_size,
            window=tcfg.window,
            balanced=tcfg.balanced,
            num_workers=tcfg.num_workers,
            split=split,
            seed=seed,
            whole_batches=True,
            min_frames=2,
            augment=MotionAugment.from_config(tcfg.augment),
        )

    def compiled_step(tcfg, run_dir):
        from .compiled_step import CompiledCVAEStep

        return CompiledCVAEStep(tcfg.compile_joint_bucket, run_dir)

    return ModelSpec("cvae", CVAEConfig, PRESETS, GraphCVAE, step, loader, compiled_step=compiled_step)


def _flow_spec() -> ModelSpec:
    from .flow import training

    return training.SPEC


_FACTORIES: dict[str, Callable[[], ModelSpec]] = {"cvae": _cvae_spec, "flow": _flow_spec}
_CACHE: dict[str, ModelSpec] = {}

#: The registered model names (what ``topocap train|eval`` offers).
NAMES = tuple(_FACTORIES)


def get(name: str) -> ModelSpec:
    """The registry entry of ``name``; ValueError listing the names for an unknown one."""
    if name not in _FACTORIES:
        raise ValueError(f"unknown model {name!r}; registered: {sorted(_FACTORIES)}")
    if name not in _CACHE:
        _CACHE[name] = _FACTORIES[name]()
    return _CACHE[name]


def name_of(cfg: Any) -> str:
    """The registry name whose config class ``cfg`` is an instance of."""
    for name in _FACTORIES:
        if isinstance(cfg, get(name).config_cls):
            return name
    raise ValueError(f"{type(cfg).__name__} is not the config of a registered model")

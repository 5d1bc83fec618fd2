"""What a model gives the registry (:mod:`topocap_model.registry`): :class:`ModelSpec`.

``topocap train|eval NAME``, the training loop, evaluation and the checkpoints read everything that differs
between models from the model's spec, so a model is one spec and the modules it names; nothing else in the
package knows which models exist. The spec's callables:

* ``build(cfg) -> nn.Module``: a fresh model.
* ``step(net, batch, cfg) -> (loss, parts)``: forward and loss of one batch; ``parts`` maps names to floats.
* ``loader(data, tcfg, cfg, split, seed) -> DataLoader``: the training batches.
* ``prepare(model, cfg, tcfg, data, split, device)``: once before training from scratch (not on resume),
  e.g. loading the frozen CVAE into the flow model or measuring latent statistics; may be None.
* ``compiled_step(cfg, run_dir) -> step | None``: a compiled drop-in for ``step``, or None when ``cfg`` does not
  ask for one; may be None (the model has none).
* ``schedule(cfg, done) -> cfg``: the model config the step is given when ``done`` (in [0, 1]) of the training
  budget is used (:func:`topocap_model.training.optim.budget_fraction`), e.g. the flow model's keyframe warm-up;
  it returns ``cfg`` itself where nothing changes. May be None: the config as set throughout.
* ``evaluate(model, data, split, options) -> rows``: the evaluation rows of one split (the model's rows, then
  the baselines' when ``options.baselines``), as dicts with ``split``, ``model``, ``clips`` and every metric of
  :data:`topocap_model.metrics.METRICS` (:func:`topocap_model.evaluate.format_table` prints them).
  ``options`` is an :class:`EvalOptions`; with ``options.groups`` the rows also come per clip group
  (:func:`topocap_model.evaluate.clip_group`, a ``group`` key), with ``options.per_clip`` one row per clip and
  predictor follows (a ``clip_id`` key). ``split`` None: every clip of the folder, whatever its split.
* ``add_eval_arguments(parser)``: the model's own options of ``topocap eval NAME`` (they land in
  ``options.extra``); may be None.

Model-specific training options (compilation, augmentation, caches) are fields of the model's config, set as
``model.KEY=VALUE``; :class:`topocap_model.config.TrainConfig` holds what every model's training shares.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class EvalOptions:
    """What ``topocap eval`` asks of every model: the window (None: whole clips), batch size, device, whether
    to add the baselines' rows, rows per clip group (``groups``) and per clip (``per_clip``), and the model's own
    options (``extra``, from ``add_eval_arguments``)."""

    window: int | None = 64
    batch_size: int = 16
    device: str = "cpu"
    baselines: bool = True
    groups: bool = False
    per_clip: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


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
    evaluate: Callable[[Any, Any, str | None, EvalOptions], list[dict[str, Any]]] | None = None
    add_eval_arguments: Callable[[argparse.ArgumentParser], None] | None = None

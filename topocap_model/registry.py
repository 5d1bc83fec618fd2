"""The model registry: name -> :class:`~topocap_model.spec.ModelSpec`.

``topocap train|eval NAME``, the training loop and the checkpoints go through this table: every checkpoint
stores the model's registry name and its config (``asdict``), and :func:`topocap_model.checkpoint.load_model`
rebuilds the model from them.

The built-in models are named here by the module that holds their spec (``SPEC``), imported when first asked
for: the registry depends on no model, so a model's modules may use the checkpoints and the training loop,
which use the registry. Another model registers its spec with :func:`register` (before ``topocap_model.cli.main``
runs, for the command line) and touches no file of the built-in ones.
"""

from __future__ import annotations

import importlib

from .spec import ModelSpec

#: The built-in models: name -> the module whose ``SPEC`` is the model's spec.
BUILTIN: dict[str, str] = {"cvae": "topocap_model.cvae.spec", "flow": "topocap_model.flow.training"}
_SPECS: dict[str, ModelSpec] = {}

#: The built-in model names (:func:`names` adds those registered since).
NAMES = tuple(BUILTIN)

__all__ = ["BUILTIN", "NAMES", "ModelSpec", "get", "name_of", "names", "register", "unregister"]


def register(spec: ModelSpec) -> None:
    """Add ``spec`` under ``spec.name``; ValueError when a different spec already has the name."""
    if not isinstance(spec, ModelSpec):
        raise TypeError(f"register() takes a ModelSpec, not {type(spec).__name__}")
    if spec.name in BUILTIN or (spec.name in _SPECS and _SPECS[spec.name] is not spec):
        raise ValueError(f"a model named {spec.name!r} is already registered")
    _SPECS[spec.name] = spec


def unregister(name: str) -> None:
    """Remove a model added by :func:`register` (the built-in ones stay)."""
    if name in BUILTIN:
        raise ValueError(f"{name!r} is a built-in model")
    _SPECS.pop(name, None)


def names() -> tuple[str, ...]:
    """Every registered model name: the built-in ones, then those added by :func:`register`."""
    return (*BUILTIN, *(n for n in _SPECS if n not in BUILTIN))


def get(name: str) -> ModelSpec:
    """The spec of ``name``; ValueError listing the names for an unknown one."""
    if name not in _SPECS:
        if name not in BUILTIN:
            raise ValueError(f"unknown model {name!r}; registered: {sorted(names())}")
        _SPECS[name] = importlib.import_module(BUILTIN[name]).SPEC
    return _SPECS[name]


def name_of(cfg) -> str:
    """The registry name whose config class ``cfg`` is an instance of."""
    for name in names():
        if isinstance(cfg, get(name).config_cls):
            return name
    raise ValueError(f"{type(cfg).__name__} is not the config of a registered model")

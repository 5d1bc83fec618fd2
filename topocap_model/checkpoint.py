"""Checkpoints: resumable training state (``.pt``) and published weights (``model.safetensors`` + ``config.json``).

A run folder holds

* ``last.pt`` (and ``final.pt`` at the end): the resumable training state, a ``torch.save`` of a dict with
  ``model_name`` (the registry name), ``model_config`` and ``train_config`` (``asdict`` of the dataclasses),
  ``model`` and ``ema`` state dicts, the optimizer state, the step and the elapsed time. Nothing in it is
  pickled code, so ``torch.load(..., weights_only=True)`` reads it;
* ``model.safetensors`` and ``config.json`` beside it: the weights to use (the EMA when there is one) and
  ``{"model_name", "model_config", "train_config", "step", "weights"}``. This pair is what ``eval``,
  ``retarget`` and ``animate`` read; it holds no optimizer state.

:func:`load_model` takes either form (a run folder, its ``model.safetensors``, or a ``.pt``) and rebuilds the
model from the stored name and config. Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import copy
import json
import math
import os
import pickletools
import types
import typing
import zipfile
from dataclasses import asdict, fields, is_dataclass
from pathlib import Path
from typing import Any

import torch

WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def _atomic(path: Path, write) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)
    return path


def save(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write a training state to ``path`` via a temporary file and an atomic rename."""
    return _atomic(Path(path), lambda tmp: torch.save(state, tmp))


#: the largest pickle (``data.pkl`` inside a ``.pt``) read: a training state's is a few hundred KB
MAX_PICKLE_BYTES = 16 << 20
#: the largest ``config.json`` read beside weights
MAX_CONFIG_JSON_BYTES = 1 << 20
#: what the pickle of a training state may name: dicts, tensors and their storages; nothing that computes or
#: allocates from an argument (torch's own ``weights_only`` list allows ``bytearray(2**31)``, for one)
_SAFE_GLOBALS = {
    ("collections", "OrderedDict"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_parameter"),
    ("torch", "Size"),
} | {
    ("torch", f"{kind}Storage")
    for kind in (
        "Float",
        "Double",
        "Half",
        "BFloat16",
        "Long",
        "Int",
        "Short",
        "Char",
        "Byte",
        "Bool",
        "ComplexFloat",
        "ComplexDouble",
    )
}
#: opcodes that build objects from classes found on the stack or elsewhere than an allowed global
_REFUSED_OPS = {"STACK_GLOBAL", "INST", "OBJ", "NEWOBJ", "NEWOBJ_EX", "EXT1", "EXT2", "EXT4", "PERSID"}


def check_training_state(path: Path) -> None:
    """Refuse a ``.pt`` that would cost more than its size to unpickle, before torch unpickles it.

    The file must be torch's zip format with every member stored uncompressed (so no member is larger than
    the file), a pickle of at most :data:`MAX_PICKLE_BYTES`, and a pickle that names only the globals a
    training state holds (:data:`_SAFE_GLOBALS`); its opcodes are read, nothing is built.

    Raises:
        ValueError: naming the file and the reason.
    """
    size = path.stat().st_size
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
            for info in infos:
                if info.compress_type != zipfile.ZIP_STORED or info.file_size > size:
                    raise ValueError(f"{path}: member {info.filename!r} is compressed or larger than the file")
            pickles = [i for i in infos if i.filename.endswith("data.pkl")]
            if len(pickles) != 1:
                raise ValueError(f"{path}: not a torch checkpoint (no single data.pkl)")
            if pickles[0].file_size > MAX_PICKLE_BYTES:
                raise ValueError(
                    f"{path}: its pickle is {pickles[0].file_size} bytes, above the {MAX_PICKLE_BYTES} a training "
                    "state needs"
                )
            data = z.read(pickles[0])
    except zipfile.BadZipFile as e:
        raise ValueError(f"{path}: not a torch zip checkpoint ({e})") from None
    try:
        for op, arg, _ in pickletools.genops(data):
            if op.name in _REFUSED_OPS:
                raise ValueError(f"{path}: its pickle uses {op.name}, which a training state never holds")
            if op.name == "GLOBAL":
                module, _, name = str(arg).partition(" ")
                if (module, name) not in _SAFE_GLOBALS:
                    raise ValueError(f"{path}: its pickle names {module}.{name}, which a training state never holds")
    except ValueError as e:
        if str(e).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a readable pickle ({e})") from None


def load(path: str | os.PathLike, map_location="cpu") -> dict[str, Any]:
    """Read a training state (``weights_only=True``, after :func:`check_training_state`); ValueError naming the
    file when it is not one of ours."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    check_training_state(path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises several types for a bad file
        raise ValueError(f"{path}: not a readable checkpoint ({e})") from e
    if not isinstance(state, dict) or "model_config" not in state or "model" not in state:
        raise ValueError(f"{path}: not a TopoCap checkpoint (no model_config/model)")
    state.setdefault("model_name", "cvae")  # states written before the registry held only the CVAE
    return state


def export(
    folder: str | os.PathLike,
    model_name: str,
    model_config: Any,
    train_config: Any,
    weights: dict[str, torch.Tensor],
    step: int,
    which: str = "ema",
) -> Path:
    """Write ``folder/model.safetensors`` and ``folder/config.json``; returns the weights path."""
    from safetensors.torch import save_file

    folder = Path(folder)
    # safetensors refuses shared storage and non-contiguous tensors: store independent copies.
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in weights.items()}
    meta = {
        "model_name": model_name,
        "step": int(step),
        "weights": which,
        "model_config": model_config if isinstance(model_config, dict) else asdict(model_config),
        "train_config": train_config if isinstance(train_config, dict) else asdict(train_config),
    }
    w = _atomic(folder / WEIGHTS, lambda tmp: save_file(tensors, str(tmp), metadata={"model_name": model_name}))
    _atomic(folder / CONFIG, lambda tmp: tmp.write_text(json.dumps(meta, indent=2, sort_keys=True)))
    return w


def read(path: str | os.PathLike, use_ema: bool = True, map_location="cpu") -> tuple[dict, dict[str, torch.Tensor]]:
    """``(meta, weights)`` of a run folder, a ``model.safetensors`` file or a ``.pt`` training state.

    ``meta`` has ``model_name``, ``model_config`` and ``train_config`` (and ``step``), each field checked for
    type and range (:func:`check_meta`), so whoever builds a model from it (``load_model``, the flow model's
    frozen CVAE) builds nothing a hostile file asked for.
    """
    path = Path(path)
    if path.is_dir():
        path = path / WEIGHTS
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        cfg_path = path.with_name(CONFIG)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such weights file")
        if not cfg_path.is_file():
            raise FileNotFoundError(f"{cfg_path}: missing beside {path.name} (it names the model and its config)")
        if cfg_path.stat().st_size > MAX_CONFIG_JSON_BYTES:
            raise ValueError(f"{cfg_path}: larger than the {MAX_CONFIG_JSON_BYTES} bytes a config needs")
        try:
            meta = json.loads(cfg_path.read_text())
            weights = load_file(str(path), device=str(map_location))
        except Exception as e:  # noqa: BLE001 - json and safetensors raise several types
            raise ValueError(f"{path}: not readable weights ({e})") from e
        if not isinstance(meta, dict) or "model_name" not in meta or "model_config" not in meta:
            raise ValueError(f"{cfg_path}: not a TopoCap config (no model_name/model_config)")
        check_meta(meta, path)
        return meta, weights
    state = load(path, map_location)
    check_meta(state, path)
    weights = state.get("ema") if use_ema and state.get("ema") else state["model"]
    return state, weights


#: the most a stored config may ask for (parameters and buffers, float32); a checkpoint is untrusted input
MAX_MODEL_BYTES = 4 << 30


def check_model_size(spec, cfg, path) -> int:
    """Refuse a config whose model would exceed :data:`MAX_MODEL_BYTES`, counted on the ``meta`` device (shapes
    only, nothing allocated) before the real model is built; returns the count of values."""
    try:
        with torch.device("meta"):
            probe = spec.build(cfg)
    except Exception as e:  # noqa: BLE001 - a config its model cannot be built from is refused alike ...
        if "meta" not in str(e):
            why = f"{type(e).__name__}: {e}"
            raise ValueError(f"{path}: the stored {spec.name} config does not build a model ({why})") from e
        _check_config_ints(cfg, path, spec.name)  # ... but a backbone loaded from a folder cannot go on meta
        return 0
    n = sum(t.numel() for t in probe.parameters()) + sum(t.numel() for t in probe.buffers())
    if 4 * n > MAX_MODEL_BYTES:
        raise ValueError(
            f"{path}: the stored {spec.name} config asks for {n:,} values ({4 * n / 2**30:.1f} GiB), "
            f"above the {MAX_MODEL_BYTES / 2**30:g} GiB a checkpoint may ask for"
        )
    return n


#: the largest integer a stored config may hold where its model cannot be sized on the meta device
MAX_CONFIG_INT = 1 << 14


def _check_config_ints(cfg, path, name: str) -> None:
    """Refuse a config holding an integer field (a width, a count) no CPU model of this project would use."""
    from dataclasses import fields, is_dataclass

    for f in fields(cfg) if is_dataclass(cfg) else []:
        v = getattr(cfg, f.name)
        if is_dataclass(v):
            _check_config_ints(v, path, name)
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_CONFIG_INT:
            raise ValueError(f"{path}: the stored {name} config asks for {f.name} = {v}, above {MAX_CONFIG_INT}")


#: the most blocks, layers or heads a stored config may ask for (each costs time to build, whatever its width)
MAX_CONFIG_DEPTH = 64
#: the widest integer a stored config may hold at all (widths above it are refused by the size check anyway)
MAX_CONFIG_WIDTH = 1 << 20
#: per-field bounds tighter than the above, for fields that size work rather than weights
_FIELD_MAX = {"window": 1 << 14, "batch_size": 1 << 14, "max_frames": 1 << 16}
#: a stored dict or list field holds at most this many items, this deep
_MAX_ITEMS, _MAX_NEST = 1024, 8


def _is_depth(name: str) -> bool:
    return name.endswith(("layers", "depth", "heads", "blocks"))


def _check_plain(value: Any, where: str, depth: int = 0) -> int:
    """A JSON-like value of bounded size: returns its item count; ValueError otherwise."""
    if depth > _MAX_NEST:
        raise ValueError(f"{where}: nested deeper than {_MAX_NEST}")
    if isinstance(value, dict):
        items = list(value.items())
    elif isinstance(value, list | tuple):
        items = list(enumerate(value))
    elif value is None or isinstance(value, bool | str):
        return 1
    elif isinstance(value, int | float):
        if not math.isfinite(value) or abs(value) > MAX_CONFIG_WIDTH:
            raise ValueError(f"{where}: {value!r} is out of range")
        return 1
    else:
        raise ValueError(f"{where}: a {type(value).__name__} is not a config value")
    if len(items) > _MAX_ITEMS:
        raise ValueError(f"{where}: {len(items)} items, above {_MAX_ITEMS}")
    n = 1
    for k, v in items:
        n += _check_plain(v, f"{where}.{k}", depth + 1)
        if n > _MAX_ITEMS:
            raise ValueError(f"{where}: more than {_MAX_ITEMS} values")
    return n


def _check_field(name: str, kind: Any, value: Any, where: str) -> None:
    args = typing.get_args(kind)
    if value is None and type(None) in args:
        return
    union = typing.get_origin(kind) in (typing.Union, types.UnionType)
    base = [a for a in args if a is not type(None)] if union else [kind]
    base = [typing.get_origin(b) or b for b in base]  # list[int] -> list, dict[str, Any] -> dict
    if bool in base:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: {name} = {value!r} is not true or false")
    elif int in base and float not in base:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ValueError(f"{where}: {name} = {value!r} is not an integer")
        top = MAX_CONFIG_DEPTH if _is_depth(name) else _FIELD_MAX.get(name, MAX_CONFIG_WIDTH)
        if name != "seed" and not 0 <= value <= top:
            raise ValueError(f"{where}: {name} = {value} is outside [0, {top}]")
        if name == "seed" and not 0 <= value < 2**63:
            raise ValueError(f"{where}: seed = {value} is outside [0, 2**63)")
    elif float in base:
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
            raise ValueError(f"{where}: {name} = {value!r} is not a finite number")
    elif str in base:
        if not isinstance(value, str) or len(value) > 4096:
            raise ValueError(f"{where}: {name} = {str(value)[:80]!r} is not a string of at most 4096 characters")
    elif dict in base or list in base or tuple in base:
        want = dict if dict in base else (list, tuple)
        if not isinstance(value, want):
            raise ValueError(
                f"{where}: {name} is a {type(value).__name__}, not a {'mapping' if want is dict else 'list'}"
            )
        _check_plain(value, f"{where}: {name}")
    else:
        _check_plain(value, f"{where}: {name}")


def check_config_dict(cls, d: Any, where: str) -> None:
    """Refuse a stored config whose fields are not of their declared type or in range, before anything is built.

    ``cls``: the config dataclass; ``d``: what the file holds (must be a mapping); unknown keys are ignored as
    :func:`~topocap_model.config.config_from_dict` ignores them. Integers are counts or sizes: at least 0,
    at most :data:`MAX_CONFIG_DEPTH` for layers, depths, heads and blocks, and the bounds in ``_FIELD_MAX``
    or :data:`MAX_CONFIG_WIDTH` otherwise.

    Raises:
        ValueError: naming ``where``, the field and the reason.
    """
    if not isinstance(d, dict):
        raise ValueError(f"{where}: a {type(d).__name__}, not a mapping of config fields")
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        if f.name not in d:
            continue
        kind = hints.get(f.name, Any)
        if is_dataclass(kind):
            check_config_dict(kind, d[f.name], f"{where}: {f.name}")
        else:
            _check_field(f.name, kind, d[f.name], where)


def check_meta(meta: dict, path) -> Any:
    """The registry spec of a stored ``meta`` whose model and train configs pass :func:`check_config_dict`."""
    from . import registry
    from .config import TrainConfig

    name = meta.get("model_name")
    if not isinstance(name, str):
        raise ValueError(f"{path}: model_name {str(name)[:80]!r} is not a registered model's name")
    spec = registry.get(name)
    check_config_dict(spec.config_cls, meta.get("model_config"), f"{path}: model_config")
    if meta.get("train_config") is not None:
        check_config_dict(TrainConfig, meta["train_config"], f"{path}: train_config")
    nested = meta["model_config"].get("cvae_config")
    if isinstance(nested, dict) and nested and name != "cvae":  # a model that carries a CVAE's config builds it
        check_config_dict(registry.get("cvae").config_cls, nested, f"{path}: model_config.cvae_config")
    return spec


def load_model(path: str | os.PathLike, use_ema: bool = True, map_location="cpu") -> tuple[torch.nn.Module, dict]:
    """The model stored at ``path`` (see :func:`read`), rebuilt from its registry name and config, in eval mode.

    Every config field is checked for type and range (:func:`check_meta`), then the model is sized on the
    meta device (:func:`check_model_size`), before the real model is built.
    """
    from .config import config_from_dict

    meta, weights = read(path, use_ema, map_location)
    spec = check_meta(meta, path)  # already checked by read: returns the registry spec
    cfg = config_from_dict(spec.config_cls, meta["model_config"])
    check_model_size(spec, cfg, path)
    model = spec.build(cfg)
    try:
        model.load_state_dict(weights)
    except RuntimeError as e:
        raise ValueError(f"{path}: weights do not match the stored {meta['model_name']} config ({e})") from e
    return model.eval(), meta


class EMA:
    """Exponential moving average of a model's parameters and buffers."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.model = copy.deepcopy(model).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        pairs = self._pairs(model)
        if pairs[0]:
            torch._foreach_lerp_(pairs[0], pairs[1], 1.0 - self.decay)  # one call for all floating tensors
        for e, p in zip(pairs[2], pairs[3], strict=True):
            e.copy_(p)

    def _pairs(self, model: torch.nn.Module):
        """(EMA floats, model floats, EMA others, model others), cached while ``model``'s parameters stay put."""
        key = (id(model), tuple(p.data_ptr() for p in model.parameters()))
        if getattr(self, "_key", None) != key:
            ema, cur = list(self.model.state_dict().values()), list(model.state_dict().values())
            fl = [i for i, e in enumerate(ema) if e.dtype.is_floating_point]
            rest = [i for i, e in enumerate(ema) if not e.dtype.is_floating_point]
            self._cache = (
                [ema[i] for i in fl],
                [cur[i].detach() for i in fl],
                [ema[i] for i in rest],
                [cur[i] for i in rest],
            )
            self._key = key
        return self._cache

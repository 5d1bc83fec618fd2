"""Pipeline configs: the default pipeline comes from the stage registry; a config file says what it changes.

The stage list and every option have one source each: the order of :data:`mobjaverse_pipelines.stages.REGISTRY` is the
default pipeline, and each stage's dataclass fields are its options with their defaults. A config (a YAML file
or a mapping) holds only what differs::

    description: a short text for people    # optional
    rows_per_task: 256                       # optional run options
    keep_intermediate: false
    fuse: true                               # consecutive per-clip stages run as one task
    stages: [validate_tree, {stage: split, seed: 1}]   # optional: another stage list (default: the registry's)
    skip: [render]                           # optional: stages left out of that list
    options:                                 # optional: options over each stage's defaults
      vlm_filter: {views: 3, size: 128}

Every name is checked: an unknown top-level key, stage (in ``stages``, ``skip`` or ``options``) or option is a
``ValueError`` naming the config and what is known. :func:`resolve` returns each stage with *all* its options
(defaults filled in), which is what a run records and fingerprints; ``python -m mobjaverse_pipelines config``
prints it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

#: what a config may hold at the top level
TOP_LEVEL = ("description", "rows_per_task", "keep_intermediate", "fuse", "stages", "skip", "options")


def default_stage_names() -> list[str]:
    """The default pipeline's stages: the registry's, in its order."""
    from .stages import DEFAULT_STAGES

    return list(DEFAULT_STAGES)


def stage_defaults(key: str) -> dict[str, Any]:
    """Every option of stage ``key`` with its default (its dataclass fields)."""
    from .tasks import stage_class

    cls = stage_class(key)
    out = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
        else:
            raise TypeError(f"stage {key}: option {f.name!r} has no default; every stage option needs one")
    return out


def _names(value, what: str, source: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
        raise ValueError(f"{source}: '{what}' must be a list of stage names, got {value!r}")
    return value


def _known(key: str, source: str, what: str) -> None:
    from .stages import REGISTRY

    if key not in REGISTRY:
        raise ValueError(f"{source}: {what}: unknown stage {key!r}; known: {sorted(REGISTRY)}")


def _entries(cfg: dict, source: str) -> list[tuple[str, dict[str, Any]]]:
    """``(stage, options given)`` in order: the config's ``stages`` or the registry's, less ``skip``."""
    if "stages" not in cfg:
        entries = [(k, {}) for k in default_stage_names()]
    else:
        if not isinstance(cfg["stages"], list) or not cfg["stages"]:
            raise ValueError(f"{source}: 'stages' must be a non-empty list (leave it out for the default pipeline)")
        entries = []
        for i, entry in enumerate(cfg["stages"]):
            if isinstance(entry, str):
                entry = {"stage": entry}
            if not isinstance(entry, dict) or not isinstance(entry.get("stage"), str):
                raise ValueError(f"{source}: stages[{i}] must be a name or a mapping with 'stage'")
            _known(entry["stage"], source, f"stages[{i}]")
            entries.append((entry["stage"], {k: v for k, v in entry.items() if k != "stage"}))
    names = [k for k, _ in entries]
    if len(set(names)) != len(names):
        raise ValueError(f"{source}: a stage appears twice in {names}")
    skip = _names(cfg.get("skip", []), "skip", source)
    for k in skip:
        _known(k, source, "skip")
        if k not in names:
            raise ValueError(f"{source}: skip: {k!r} is not a stage of this pipeline: {names}")
    entries = [(k, p) for k, p in entries if k not in skip]
    if not entries:
        raise ValueError(f"{source}: every stage is skipped")
    return entries


def resolve(cfg: dict[str, Any] | None, source: str = "config") -> dict[str, Any]:
    """A checked config with the defaults filled in: ``{"rows_per_task", "keep_intermediate", "stages":
    [(stage, every option), ...]}``."""
    cfg = {} if cfg is None else cfg
    if not isinstance(cfg, dict):
        raise ValueError(f"{source}: expected a mapping, got {type(cfg).__name__}")
    unknown = sorted(set(cfg) - set(TOP_LEVEL))
    if unknown:
        raise ValueError(f"{source}: unknown top-level key(s) {unknown}; known: {list(TOP_LEVEL)}")
    entries = _entries(cfg, source)
    options = cfg.get("options") or {}
    if not isinstance(options, dict):
        raise ValueError(f"{source}: 'options' must map stage names to their options")
    names = [k for k, _ in entries]
    for k, given in options.items():
        _known(k, source, "options")
        if k not in names:
            raise ValueError(f"{source}: options: {k!r} is not a stage of this pipeline: {names}")
        if not isinstance(given, dict):
            raise ValueError(f"{source}: options: {k}: expected a mapping of options, got {given!r}")
    from .tasks import stage_class

    stages = []
    for k, given in entries:
        extra = options.get(k) or {}
        twice = sorted(set(given) & set(extra))
        if twice:
            raise ValueError(f"{source}: stage {k}: option(s) {twice} given both in 'stages' and in 'options'")
        params = {**stage_defaults(k), **given, **extra}
        try:
            stage_class(k).from_config(params)  # unknown options, and the stage's own checks of their values
        except (ValueError, TypeError) as e:
            raise ValueError(f"{source}: {e}") from None
        stages.append((k, params))
    rows = cfg.get("rows_per_task", 256)
    if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
        raise ValueError(f"{source}: rows_per_task must be a positive integer, got {rows!r}")
    fuse = cfg.get("fuse", True)
    if not isinstance(fuse, bool):
        raise ValueError(f"{source}: fuse must be true or false, got {fuse!r}")
    return {
        "rows_per_task": rows,
        "keep_intermediate": bool(cfg.get("keep_intermediate", False)),
        "fuse": fuse,
        "stages": stages,
    }


def load_yaml(path) -> dict[str, Any] | None:
    """The mapping a YAML config file holds (None for an empty file)."""
    try:
        import yaml
    except ImportError as e:
        raise ImportError("reading pipeline configs needs pyyaml: pip install 'mobjaverse[pipeline]'") from e
    with open(path) as f:
        try:
            return yaml.safe_load(f)
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: not valid YAML: {e}") from None


def to_yaml(resolved: dict[str, Any], description: str | None = None) -> str:
    """A resolved config as a complete YAML config (every stage, every option), which reads back the same."""
    import yaml

    from mobjaverse.tasks.plan import jsonable

    doc: dict[str, Any] = {} if description is None else {"description": description}
    doc["rows_per_task"] = resolved["rows_per_task"]
    doc["keep_intermediate"] = resolved["keep_intermediate"]
    doc["fuse"] = resolved.get("fuse", True)
    doc["stages"] = [{"stage": k, **{o: jsonable(v) for o, v in p.items()}} for k, p in resolved["stages"]]
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=False, width=119)

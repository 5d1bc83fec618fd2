"""The user's configuration file: settings a command line would otherwise need every time.

Looked up in order: ``$MOBJAVERSE_CONFIG``, ``./mobjaverse.toml``, ``~/.config/mobjaverse/config.toml``
(``$XDG_CONFIG_HOME`` respected). TOML; the keys known today::

    [blender]
    python = "/opt/blender-env/bin/python"   # the Blender environment's python (bpy 5.0.1)

Relative paths are taken relative to the file's folder. A missing file is no configuration; an unreadable
one is a ValueError naming it.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

ENV_VAR = "MOBJAVERSE_CONFIG"


def config_path() -> Path | None:
    """The configuration file in use, or None."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    xdg = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    for p in (Path.cwd() / "mobjaverse.toml", xdg / "mobjaverse" / "config.toml"):
        if p.is_file():
            return p
    return None


def load() -> dict[str, Any]:
    """The configuration as a dict (empty without a file)."""
    p = config_path()
    if p is None or not p.is_file():
        if p is not None:
            raise ValueError(f"${ENV_VAR} names {p}, which does not exist")
        return {}
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{p}: not a readable TOML configuration ({e})") from e


def get_path(section: str, key: str) -> Path | None:
    """``[section] key`` as a path (relative to the file's folder), or None when unset."""
    value = load().get(section, {}).get(key)
    if not value:
        return None
    p = Path(os.path.expanduser(str(value)))
    return p if p.is_absolute() else config_path().parent / p

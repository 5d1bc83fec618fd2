"""Versioned Arrow schemas of the project's tables (clips, assets, decisions, failures)."""

# This folder installs as the package 'mobjaverse_schemas'; imported under the folder's own name (from the repo
# root) it would be a second copy of every module.
if __name__ != "mobjaverse_schemas":
    raise ImportError(f"import mobjaverse_schemas, not {__name__} (installed by: pip install -e .)")


from .arrays import SHAPE_SYMBOLS, array_columns
from .tables import ASSET_SCHEMA, CLIP_SCHEMA, DECISIONS_SCHEMA, FAILURES_SCHEMA, SCHEMA_VERSION, SCHEMAS, describe
from .vocabulary import CATEGORIES, SPLITS, TRAIN, VAL_SEEN, VAL_UNSEEN, VALIDATION_SPLITS

__all__ = [
    "ASSET_SCHEMA",
    "CLIP_SCHEMA",
    "DECISIONS_SCHEMA",
    "FAILURES_SCHEMA",
    "SCHEMA_VERSION",
    "SCHEMAS",
    "describe",
    "SHAPE_SYMBOLS",
    "array_columns",
    "CATEGORIES",
    "SPLITS",
    "TRAIN",
    "VAL_SEEN",
    "VAL_UNSEEN",
    "VALIDATION_SPLITS",
]

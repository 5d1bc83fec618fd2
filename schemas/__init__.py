"""Versioned Arrow schemas of the project's tables (clips, assets, decisions, failures)."""

from .arrays import SHAPE_SYMBOLS, array_columns
from .tables import ASSET_SCHEMA, CLIP_SCHEMA, DECISIONS_SCHEMA, FAILURES_SCHEMA, SCHEMA_VERSION, SCHEMAS, describe
from .vocabulary import CATEGORIES, SPLITS, TRAIN, VAL_SEEN, VAL_UNSEEN, VALIDATION_SPLITS

__all__ = [
    "ASSET_SCHEMA", "CLIP_SCHEMA", "DECISIONS_SCHEMA", "FAILURES_SCHEMA", "SCHEMA_VERSION", "SCHEMAS", "describe",
    "SHAPE_SYMBOLS", "array_columns", "CATEGORIES", "SPLITS", "TRAIN", "VAL_SEEN", "VAL_UNSEEN", "VALIDATION_SPLITS",
]

"""Versioned Arrow schemas of the project's tables (clips, assets, decisions, failures)."""

from .tables import ASSET_SCHEMA, CLIP_SCHEMA, DECISIONS_SCHEMA, FAILURES_SCHEMA, SCHEMA_VERSION, SCHEMAS, describe

__all__ = [
    "ASSET_SCHEMA", "CLIP_SCHEMA", "DECISIONS_SCHEMA", "FAILURES_SCHEMA", "SCHEMA_VERSION", "SCHEMAS", "describe",
]

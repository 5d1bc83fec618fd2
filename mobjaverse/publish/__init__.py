"""``mobjaverse publish``: a curated folder as a Hugging Face-ready dataset (Parquet per split, card, metadata).

Reads only the curated folder's files (clip, asset tables, ``pipeline.json``, ``report/``); see docs/publish.md.
"""

from .build import PublishResult, publish
from .layout import final_clip_table
from .push import push

__all__ = ["PublishResult", "final_clip_table", "publish", "push"]

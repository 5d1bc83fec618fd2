"""A static HTML browser of a dataset folder (``mobjaverse browse DATASET --out SITE``).

The site opens from disk (``file://``) or from any static file server: an index, one page per split and per
category with filters by joint count, category and name, and one page per clip with its metadata, its
decision rows and the review app's 3D player (:mod:`mobjaverse.viewer`) playing the clip's glTF export.
See ``docs/browse.md``.
"""

from __future__ import annotations

from .site import SiteResult, build_site
from .source import DatasetSource, resolve

__all__ = ["DatasetSource", "SiteResult", "build_site", "resolve"]

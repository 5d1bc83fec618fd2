"""Where assets come from: manifests of candidate files, source selectors, and a resumable fetcher.

* :mod:`.manifest`: the manifest table (path or URL, sha256, licence, source URL, source metadata).
* :mod:`.objaverse_xl`: animated candidates from the Objaverse-XL annotation tables.
* :mod:`.fetch`: downloads a manifest's files with checksums, resumably (the ``objaverse`` package's XL API
  for the sources it serves, fsspec for direct URLs).
"""

from .manifest import MANIFEST_SCHEMA, read_manifest, write_manifest

__all__ = ["MANIFEST_SCHEMA", "read_manifest", "write_manifest"]

"""A tiny reader for ingest tests: a ``.mjv`` file holds JSON describing a generated clip, or a failure to raise."""

from __future__ import annotations

import json
import os
from pathlib import Path

from mobjaverse import synthetic
from mobjaverse.data import ReadResult
from mobjaverse.readers.base import IngestError, check_file, sha256_file


def read_fake(path: Path, *, fps: float = 30.0, limits=None, **_) -> ReadResult:
    check_file(path)
    spec = json.loads(Path(path).read_text())
    if spec.get("fail"):
        raise IngestError(spec["fail"], "fixture asked to fail", path)
    if spec.get("crash"):
        raise RuntimeError("reader bug")
    if spec.get("exit"):
        os._exit(3)
    if spec.get("hog"):
        hog = bytearray(spec["hog"] << 20)  # a reader asking for far more memory than the file is worth
        del hog
    if spec.get("grow"):  # a reader allocating without bound, 16 MB at a time (each page touched)
        import numpy as np

        held = []
        while True:
            held.append(np.ones(2 << 20))
    if spec.get("hold"):  # one allocation of ``hold`` MB, then a long C call no exception can interrupt
        import time

        import numpy as np

        held = np.ones(spec["hold"] << 17)
        time.sleep(600)
        del held
    if spec.get("sleep"):  # a long C call holding nothing
        import time

        time.sleep(spec["sleep"])
    if spec.get("spin"):  # a reader busy in Python code for ``spin`` seconds, allocating nothing, then done
        import time

        end = time.monotonic() + spec["spin"]
        while time.monotonic() < end:
            pass
    if spec.get("hang"):
        while True:  # a reader stuck in Python code (a quadratic walk, a loop a hostile file makes endless)
            pass
    clip = synthetic.make_clip(spec["index"], spec.get("joints", 8), spec.get("frames", 12), fps=fps)
    sha = sha256_file(path)
    prov = clip.provenance.__class__(str(path), sha, "mjv", None, fps)
    clip = clip.replace(provenance=prov, clip_id=f"{sha[:16]}/0000", asset_id=sha[:16])
    asset = synthetic.make_asset(clip)
    return ReadResult([asset], [clip], ["fixture warning"])

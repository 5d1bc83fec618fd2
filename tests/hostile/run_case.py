"""Read one hostile file in this process, under the memory ceiling the caller set, and report as JSON.

``python -m tests.hostile.run_case FILE [--memory-mb N]`` prints ``{"reason": ..., "clips": ..., "leak": ...}``:
the IngestError reason (or ``"ok"`` with the clip count), and whether any array of the result holds the
canary's bytes.
"""

from __future__ import annotations

import json
import resource
import sys

import numpy as np


def _arrays(obj, depth=0):
    if depth > 4:
        return
    if isinstance(obj, np.ndarray):
        yield obj
    elif isinstance(obj, (bytes, bytearray, memoryview)):
        yield np.frombuffer(bytes(obj), dtype=np.uint8)
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _arrays(v, depth + 1)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _arrays(v, depth + 1)
    elif hasattr(obj, "__dict__") or hasattr(obj, "__dataclass_fields__"):
        fields = getattr(obj, "__dataclass_fields__", None) or vars(obj)
        for k in fields:
            yield from _arrays(getattr(obj, k, None), depth + 1)


def leaks(result, canary: bytes) -> bool:
    """Whether any array or byte string reachable from ``result`` holds a run of the canary's bytes."""
    probe = canary[:64]
    for a in _arrays(result):
        if a.dtype == object:
            continue
        if probe in np.ascontiguousarray(a).tobytes() or (a.dtype.kind == "f" and np.any(np.isclose(a, 7654.321))):
            return True
    return False


def main(argv: list[str]) -> int:
    path = argv[0]
    if "--memory-mb" in argv:
        mb = int(argv[argv.index("--memory-mb") + 1])
        resource.setrlimit(resource.RLIMIT_AS, (mb << 20, mb << 20))
    from mobjaverse.readers import read_file
    from mobjaverse.readers.base import IngestError

    from .corpus import CANARY_VALUES

    try:
        result = read_file(path)
    except IngestError as e:
        out = {"reason": e.reason, "message": e.message, "names_file": str(path) in str(e)}
    except MemoryError:
        out = {"reason": "MemoryError"}
    else:
        out = {"reason": "ok", "clips": len(result.clips), "leak": leaks(result, CANARY_VALUES.tobytes())}
    sys.stdout.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

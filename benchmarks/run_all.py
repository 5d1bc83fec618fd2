"""Run every benchmark in turn: ``make bench`` (or ``python -m benchmarks.run_all [NAME ...]``).

Each benchmark prints its own table with ratios against a baseline measured in the same run. Extra
arguments after ``--`` go to every benchmark (for example ``-- --clips 500`` for a quick pass).
"""

from __future__ import annotations

import importlib
import logging
import sys
import time

BENCHMARKS = [  # one a line, so that adding one never conflicts with another
    "bench_shards",
    "bench_kinematics",
    "bench_train",
    "bench_flow",  # the flow model's training step by visual encoder (bench_train --model flow)
    "bench_pipeline",
    "bench_blender",
    "bench_fbx",  # the native FBX reader against the warm Blender pool (docs/readers-fbx.md)
    "bench_categories",
    "bench_scale",
    "bench_publish",
    "bench_render",  # rendering backends and the VLM judge (docs/render.md, docs/vlm.md)
    "bench_review",
    "bench_soak",  # 1,000 mixed hostile and good files on 2 workers (docs/security.md)
    "bench_limits",  # per-file time/memory watchdog and the .blend container check (docs/security.md)
]

log = logging.getLogger("benchmarks")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:
        k = argv.index("--")
        argv, extra = argv[:k], argv[k + 1 :]
    names = argv or BENCHMARKS
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    failed = []
    for name in names:
        log.info("\n=== %s ===", name)
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(f"benchmarks.{name}")
            rc = mod.main(extra)
        except ImportError as e:
            log.warning("%s skipped: %s", name, e)
            continue
        except SystemExit as e:  # a benchmark's argument parser refused its arguments
            log.error("%s exited: %s", name, e)
            failed.append(name)
            continue
        except Exception:  # one benchmark's failure should not hide the others
            log.exception("%s failed", name)
            failed.append(name)
            continue
        if isinstance(rc, int) and not isinstance(rc, bool) and rc != 0:  # some return their results instead
            failed.append(name)
        log.info("(%s took %.1f s)", name, time.perf_counter() - t0)
    if failed:
        log.error("failed: %s", ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())

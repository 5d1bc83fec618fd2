"""The flow model's training step, one visual encoder against another: ``bench_train.py --model flow``.

    python benchmarks/bench_flow.py [--encoders builtin keypoints joints] [--image-size 64] [--rounds 3]
                                    [KEY=VALUE ...]

Everything is :mod:`benchmarks.bench_train`'s (its docstring says what is measured and how); this entry point
lets ``make bench`` run both models' figures.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import bench_train  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    return bench_train.main(["--model", "flow", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    main()

"""Run logs: a CSV file that survives resume, and TensorBoard when it is installed."""

from __future__ import annotations

import csv
from pathlib import Path


class CsvLog:
    """Append rows to a CSV file; the header is the first row's keys (kept on resume)."""

    def __init__(self, path: Path, resume: bool):
        self.path = path
        self._fields: list[str] | None = None
        self._fh = open(path, "a" if resume and path.is_file() else "w", newline="")  # noqa: SIM115
        if resume and path.is_file() and path.stat().st_size:
            with open(path) as f:
                self._fields = next(csv.reader(f), None)
        self._w = None

    def write(self, row: dict) -> None:
        if self._fields is None:
            self._fields = list(row)
        if self._w is None:
            self._w = csv.DictWriter(self._fh, fieldnames=self._fields, extrasaction="ignore")
            if self._fh.tell() == 0:
                self._w.writeheader()
        self._w.writerow(row)
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def tensorboard(out: Path):
    """A SummaryWriter under ``out/tb``, or None when TensorBoard is not installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(out / "tb"))

"""Statistics: the last stage writes the report (``report/``) over the curated clips and every stage's counts.

It runs once in the driver (``streams = False``) and reads only light columns and the stages'
summaries; see :mod:`mobjaverse_pipelines.report` for what the report holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mobjaverse_schemas import layout

from ..base import Stage
from ..report import write_report


@dataclass
class Stats(Stage):
    """Write ``report/report.md``, ``report/report.json`` and the PNG plots.

    Attributes:
        plots: draw the PNG plots (matplotlib).
    """

    name = "stats"
    streams = False
    plots: bool = True

    @classmethod
    def preload(cls) -> None:
        from ..report import preload_plotting

        preload_plotting()

    def outside_dirs(self, run_dir: Path) -> list[Path]:
        return [layout.report_dir(run_dir), layout.sheets_dir(run_dir)]

    def run_once(self, context) -> dict:
        md = write_report(context.run_dir, context.input_dir, plots=self.plots)
        return {"report": str(md.relative_to(context.run_dir))}

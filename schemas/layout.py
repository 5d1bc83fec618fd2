"""The dataset-folder contract: the name of every folder, table and bookkeeping file the project writes or reads.

Every module that builds a path inside a dataset folder builds it here (``tests/test_layout.py`` greps the
sources for names joined by hand), so a change of layout is a change of this module. It only names paths; it
reads nothing (where reading is needed, as for the final clip table, :mod:`mobjaverse.publish.layout` does it
with these names).

A **table** is a folder of Parquet shards, ``<root>/<table>/<prefix>-NNNNN.parquet`` (:func:`table_dir`).

An **ingest folder** (``mobjaverse ingest``)::

    clips/  assets/  failures/          the three tables (INGEST_TABLES)
    00_ingest/                          the ingest's bookkeeping: a task-framework stage folder
        _config.json                    its inputs and options, recorded once and checked on every rerun
        _done/task-00007.json           completion marker of each task
    logs/blender/                       the Blender workers' logs

A **curated folder** (``python -m mobjaverse_pipelines run`` or ``mobjaverse curate``)::

    pipeline.json                       the stages and options of the run, and its input
    clips/                              the curated clip table: the one clip table in the folder
    decisions/                          one row per clip a stage dropped or changed, every stage
    assets/  failures/                  the ingest's tables (or the asset table a stage rewrote)
    _manifest/<table>.json              sizes and checksums of tables committed outside a task
    report/                             report.md, report.json, PNG plots; sheets/ (contact sheets)
    README.md                           the dataset card (one Hugging Face ``datasets`` config per table)
    vlm_verdicts/  review/  renders/    side tables and files of the stages that read outside state
    videos/  features/                  tables TopoCap adds (``topocap render-videos``, the feature cache)
    01_validate_tree/                   one stage folder per stage, numbered in pipeline order (stage_dir)
        _config.json                    the stage's options and its input's fingerprint
        _plan.json                      dataset-level stages only: the global decision, made once
        _warnings.json                  what that plan warns of
        _done/task-00000.json           completion marker of each task
        _stage.json                     written last: the stage is complete
        clips/                          the stage's clip table while the next stage has not consumed it
        input.kept/                     the input a stage that reads outside state keeps (not named clips/)

A **published folder** (``mobjaverse publish``)::

    README.md  LICENSE.md               the dataset card, the licences when the clips do not share one
    data/<split>-NNNNN-of-MMMMM.parquet the clip table, one file series per split
    meta/info.json  meta/sources.csv  meta/pipeline.json
    images/                             the report's plots and contact sheets
    assets/                             the rigs, with ``--assets``

**One marker dialect**: every stage of the task framework (ingest, each curation stage) keeps its bookkeeping
in its own stage folder, with the same file names: ``_config.json`` (what the stage was asked to do),
``_plan.json`` (a decision over the whole input, where the stage makes one), ``_done/<task>.json`` (one marker
per committed task, listing its files with sizes and checksums, paths relative to the run's root) and
``_stage.json`` (the stage complete). Markers of files committed outside any task are ``_manifest/<name>.json``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

# -- tables -------------------------------------------------------------------------------------------------------
CLIPS = "clips"
ASSETS = "assets"
FAILURES = "failures"
DECISIONS = "decisions"
#: TopoCap's tables beside a curated clip table: rendered videos and their cached image features
VIDEOS = "videos"
FEATURES = "features"
#: the tables an ingest writes, in the order its tasks commit them
INGEST_TABLES = (CLIPS, ASSETS, FAILURES)
#: the tables of a finished curated folder, in the order its dataset card names them
CURATED_TABLES = (CLIPS, DECISIONS, FAILURES, ASSETS)
#: every table name a dataset folder may hold
TABLES = (CLIPS, ASSETS, FAILURES, DECISIONS, VIDEOS, FEATURES)

# -- task-framework bookkeeping (one dialect for ingest and curation) ---------------------------------------------
CONFIG_FILE = "_config.json"
PLAN_FILE = "_plan.json"
WARNINGS_FILE = "_warnings.json"
DONE_DIR = "_done"
STAGE_FILE = "_stage.json"
MANIFEST_DIR = "_manifest"
#: the ingest's stage folder: stage 0 of its folder
INGEST_STAGE = "ingest"
#: the bookkeeping folder of ingest folders written before the one dialect (``plan.json``, ``task-NNNNN.done``)
LEGACY_INGEST_TASKS_DIR = "_tasks"

# -- curated folder -----------------------------------------------------------------------------------------------
PIPELINE_FILE = "pipeline.json"
CARD_FILE = "README.md"
REPORT_DIR = "report"
REPORT_JSON = "report.json"
REPORT_MD = "report.md"
SHEETS_DIR = "sheets"
PREVIEWS_DIR = "previews"
RENDERS_DIR = "renders"
REVIEW_DIR = "review"
VERDICTS_DIR = "vlm_verdicts"
LOGS_DIR = "logs"
#: where the input of a ``keeps_input`` stage (manual_review) stays in a finished folder: not named ``clips``, so
#: that the folder still holds one clip table for duckdb's ``**/clips`` and pyarrow.dataset
KEPT_INPUT = "input.kept"

# -- published folder ---------------------------------------------------------------------------------------------
LICENCE_FILE = "LICENSE.md"
DATA_DIR = "data"
META_DIR = "meta"
INFO_FILE = "info.json"
SOURCES_FILE = "sources.csv"
IMAGES_DIR = "images"

#: a stage folder's name: two digits, an underscore, the stage's registry key
_STAGE_NAME = re.compile(r"^([0-9]{2})_(.+)$", re.DOTALL)


def table_dir(root: str | os.PathLike, table: str) -> Path:
    """The folder of ``table``'s shards under ``root`` (``root/clips``).

    Raises:
        ValueError: ``table`` is not a table of the contract (:data:`TABLES`).
    """
    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}; the tables of a dataset folder are {TABLES}")
    return Path(root) / table


def clips_dir(root: str | os.PathLike) -> Path:
    """The clip table's folder under ``root`` (``root/clips``): the table every reader looks for first."""
    return Path(root) / CLIPS


def stage_name(index: int, name: str) -> str:
    """The folder name of stage ``name`` at 1-based position ``index`` of a pipeline (``01_validate_tree``)."""
    if not 0 <= index <= 99:
        raise ValueError(f"a stage's position is 0..99, got {index}")
    if not name or "/" in name or "\\" in name:
        raise ValueError(f"{name!r} cannot name a stage folder")
    return f"{index:02d}_{name}"


def stage_dir(root: str | os.PathLike, index: int, name: str) -> Path:
    """The stage folder of stage ``name`` at position ``index`` under ``root`` (``root/01_validate_tree``)."""
    return Path(root) / stage_name(index, name)


def is_stage_dir(path: str | os.PathLike) -> bool:
    """Whether ``path``'s name is a stage folder's (``NN_name``); it does not look at the disk."""
    return _STAGE_NAME.match(Path(path).name) is not None


def stage_key(path: str | os.PathLike) -> str:
    """The stage's registry key a stage folder is named after (``01_validate_tree`` -> ``validate_tree``).

    Raises:
        ValueError: ``path`` is not named as a stage folder.
    """
    m = _STAGE_NAME.match(Path(path).name)
    if m is None:
        raise ValueError(f"{path} is not a stage folder (NN_name)")
    return m.group(2)


def stage_dirs(root: str | os.PathLike) -> list[Path]:
    """The stage folders under ``root`` that exist, in pipeline order (an absent ``root`` has none)."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and is_stage_dir(p))


#: the name of an ingest folder's stage folder
INGEST_STAGE_DIR = stage_name(0, INGEST_STAGE)


def ingest_stage_dir(root: str | os.PathLike) -> Path:
    """An ingest folder's stage folder (``root/00_ingest``), which holds its configuration and task markers."""
    return Path(root) / INGEST_STAGE_DIR


def config_path(stage: str | os.PathLike) -> Path:
    """A stage folder's ``_config.json``: what the stage was asked to do, checked on every rerun."""
    return Path(stage) / CONFIG_FILE


def plan_path(stage: str | os.PathLike) -> Path:
    """A stage folder's ``_plan.json``: a dataset stage's decision over its whole input."""
    return Path(stage) / PLAN_FILE


def warnings_path(stage: str | os.PathLike) -> Path:
    """A stage folder's ``_warnings.json``: what its plan warns of."""
    return Path(stage) / WARNINGS_FILE


def done_dir(stage: str | os.PathLike) -> Path:
    """A stage folder's ``_done/``: the completion markers of its tasks."""
    return Path(stage) / DONE_DIR


def task_name(index: int) -> str:
    """The name of task ``index`` of a stage, which prefixes its shards and names its marker (``task-00007``)."""
    return f"task-{index:05d}"


def marker_path(stage: str | os.PathLike, task: str) -> Path:
    """The completion marker of the task named ``task`` (:func:`task_name`): ``<stage>/_done/<task>.json``."""
    return done_dir(stage) / f"{task}.json"


def stage_file(stage: str | os.PathLike) -> Path:
    """A stage folder's ``_stage.json``, written last: the stage is complete."""
    return Path(stage) / STAGE_FILE


def manifest_path(folder: str | os.PathLike, name: str) -> Path:
    """The manifest of files committed outside any task: ``<folder>/_manifest/<name>.json``."""
    return Path(folder) / MANIFEST_DIR / f"{name}.json"


#: every completion marker and manifest under a dataset folder, as :meth:`pathlib.Path.glob` patterns
MARKER_GLOB = f"**/{DONE_DIR}/*.json"
MANIFEST_GLOB = f"**/{MANIFEST_DIR}/*.json"


def kept_input_dir(stage: str | os.PathLike) -> Path:
    """Where a finished run keeps a ``keeps_input`` stage's input clip table (``<stage>/input.kept``)."""
    return Path(stage) / KEPT_INPUT


def pipeline_file(root: str | os.PathLike) -> Path:
    """A curated folder's ``pipeline.json``."""
    return Path(root) / PIPELINE_FILE


def card_file(root: str | os.PathLike) -> Path:
    """A curated or published folder's dataset card, ``README.md``."""
    return Path(root) / CARD_FILE


def report_dir(root: str | os.PathLike) -> Path:
    """A curated folder's ``report/`` (report.md, report.json, plots; ``sheets/``)."""
    return Path(root) / REPORT_DIR


def sheets_dir(root: str | os.PathLike) -> Path:
    """The contact sheets of a curated folder's report (``report/sheets``)."""
    return report_dir(root) / SHEETS_DIR


def previews_dir(root: str | os.PathLike) -> Path:
    """A folder's ``previews/`` (PNG previews and contact sheets)."""
    return Path(root) / PREVIEWS_DIR


def renders_dir(root: str | os.PathLike) -> Path:
    """A folder's ``renders/`` (one folder of frames, sheet and ``render.json`` per rendered clip)."""
    return Path(root) / RENDERS_DIR


def review_dir(root: str | os.PathLike) -> Path:
    """A curated folder's ``review/`` (the manual review's decisions and previews)."""
    return Path(root) / REVIEW_DIR


def verdicts_dir(root: str | os.PathLike) -> Path:
    """A curated folder's ``vlm_verdicts/`` (the VLM filter's verdicts, kept across reruns)."""
    return Path(root) / VERDICTS_DIR


def logs_dir(root: str | os.PathLike, what: str) -> Path:
    """Logs of ``what`` (``blender``) under a dataset folder: ``<root>/logs/<what>``."""
    return Path(root) / LOGS_DIR / what


def meta_dir(root: str | os.PathLike) -> Path:
    """A published folder's ``meta/``."""
    return Path(root) / META_DIR


def data_dir(root: str | os.PathLike) -> Path:
    """A published folder's ``data/`` (the clip table's files, per split)."""
    return Path(root) / DATA_DIR


def images_dir(root: str | os.PathLike) -> Path:
    """A published folder's ``images/`` (the report's plots and contact sheets)."""
    return Path(root) / IMAGES_DIR

"""Dedupe's plan within one group (one rig, one frame count): the binned comparison finds exactly what comparing
every clip with every kept clip finds, with a bounded number of signatures held."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse_pipelines.stages import dedupe
from mobjaverse_pipelines.stages.dedupe import Dedupe


def _all_pairs(sigs: dict[str, np.ndarray], order: list[str], tol: float) -> dict[str, str]:
    kept: list[tuple[str, np.ndarray]] = []
    out = {}
    for cid in order:
        match = next((k for k, s in kept if np.abs(sigs[cid] - s).max() <= tol), None)
        if match is None:
            kept.append((cid, sigs[cid]))
        else:
            out[cid] = match
    return out


class _View:
    def __init__(self):
        self.loads = 0

    def clip(self, cid):
        self.loads += 1
        return cid


@pytest.mark.parametrize("cache", [256, 4])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_binned_comparison_matches_all_pairs(monkeypatch, seed, cache):
    rng = np.random.default_rng(seed)
    tol = 1e-3
    sigs: dict[str, np.ndarray] = {}
    centres = rng.normal(size=(12, 4, 3, 3))
    for i in range(600):
        c = centres[rng.integers(len(centres))]
        scale = rng.choice([0.0, 0.3, 0.9, 1.0, 1.1, 3.0]) * tol  # inside, at and outside the tolerance
        sigs[f"c{i:04d}"] = c + rng.uniform(-scale, scale, size=c.shape)
    # means on bin edges (bins are 2 * tol wide): neighbours across an edge must still be compared
    edge = np.full((4, 3, 3), 10 * 2 * tol)
    sigs["e0"], sigs["e1"], sigs["e2"] = edge - 0.4 * tol, edge + 0.4 * tol, edge + 1.2 * tol
    order = list(sigs)
    rng.shuffle(order)
    monkeypatch.setattr(dedupe, "motion_signature", lambda cid: sigs[cid])
    monkeypatch.setattr(dedupe, "SIGNATURE_CACHE", cache)
    view = _View()
    got = Dedupe(tolerance=tol)._group_duplicates(view, order)
    want = _all_pairs(sigs, order, tol)
    assert got == want
    assert len(want) > 100 and len(order) - len(want) > 12  # both outcomes are common
    assert any(e in want for e in ("e0", "e1", "e2"))  # the pairs across the bin edge were found


def test_distinct_motions_are_not_compared_with_every_kept_clip(monkeypatch):
    """3,000 distinct motions of one rig: each is compared with a few neighbours, not with all kept clips."""
    rng = np.random.default_rng(0)
    sigs = {f"c{i}": rng.normal(size=(4, 3, 3)) for i in range(3000)}
    compared = []
    monkeypatch.setattr(dedupe, "motion_signature", lambda cid: compared.append(cid) or sigs[cid])
    got = Dedupe(tolerance=1e-3)._group_duplicates(_View(), list(sigs))
    assert got == {}
    assert len(compared) < 2 * len(sigs)  # each clip's signature once, plus the few recomputed candidates


def test_candidate_groups_are_those_of_a_dict_of_lists():
    """The sort-based grouping gives the groups (two or more clips of one rig hash and frame count) in the order and
    with the members a dict filled in dataset order gives, over chunked columns with nulls."""
    import pyarrow as pa

    rng = np.random.default_rng(0)
    n = 3000
    rigs = [None if k % 97 == 0 else f"r{k}" for k in rng.integers(0, 400, n)]
    frames = [None if k % 89 == 0 else int(k % 5) for k in rng.integers(0, 1000, n)]
    want: dict[tuple, list[int]] = {}
    for i, key in enumerate(zip(rigs, frames, strict=True)):
        want.setdefault(key, []).append(i)
    chunks = lambda v, t: pa.chunked_array([pa.array(v[a : a + 700], t) for a in range(0, n, 700)])  # noqa: E731
    got = dedupe.candidate_groups(chunks(rigs, pa.string()), chunks(frames, pa.int32()))
    assert [g.tolist() for g in got] == [m for m in want.values() if len(m) > 1]
    assert dedupe.candidate_groups(pa.array(["a"]), pa.array([3])) == []


@pytest.mark.parametrize("engine", ["local", "dask"])
def test_the_plan_on_the_workers_is_the_plan_made_in_the_driver(ingest, tmp_path, monkeypatch, engine):
    """Dedupe's candidate groups go to the run's workers in pieces (``DatasetView.map``), on a process pool or
    a dask cluster; the plan is the one made in the driver, duplicates and the clips kept alike."""
    from mobjaverse_pipelines import DaskExecutor, LocalExecutor
    from mobjaverse_pipelines.base import DatasetView, TaskContext

    monkeypatch.setattr(dedupe, "PIECE_CLIPS", 2)  # many pieces from the fixture's few candidate groups
    ctx = TaskContext(ingest[0], tmp_path, tmp_path / "09_dedupe", ingest[0], {})
    inline = Dedupe().plan(DatasetView(ctx))
    assert inline["candidate_groups"] >= 3 and inline["duplicates"]
    with LocalExecutor(2) if engine == "local" else DaskExecutor("local", workers=2) as ex:
        pooled = Dedupe().plan(DatasetView(ctx, executor=ex))
    assert pooled == inline


def test_view_map_keeps_the_order_and_names_a_dead_worker(ingest, tmp_path):
    from mobjaverse_pipelines import LocalExecutor
    from mobjaverse_pipelines.base import DatasetView, TaskContext
    from tests.pipelines.crash_stage import square_or_exit

    ctx = TaskContext(ingest[0], tmp_path, tmp_path / "09_dedupe", ingest[0], {})
    with LocalExecutor(2) as ex:
        view = DatasetView(ctx, executor=ex)
        assert view.map(square_or_exit, range(9, 0, -1)) == [k * k for k in range(9, 0, -1)]
        with pytest.raises(RuntimeError, match="a worker died planning piece 2 of 4"):
            view.map(square_or_exit, [1, 2, -1, 3])
    view.executor = None  # without an executor the pieces run in the driver
    assert view.map(square_or_exit, [3, 4]) == [9, 16]

"""Curation pipeline benchmark: clips/s per stage, dask against the local pool, peak memory against dataset size.

Data: generated ingest folders (:func:`mobjaverse.synthetic.defects.make_dataset`, every defect kind mixed in, so the
pruning, collapsing and merging stages do real work), cached under ``--out`` per size and seed.

0. **Against the I/O floor** (without ``--baseline``): the default pipeline without the rendering stages and the
   review (:data:`RENDERING`) on the local pool of ``--workers`` processes, against reading and rewriting the same
   shards once with pyarrow (LZ4, one process), alternated ``--rounds`` times, best of each, and the ratio of the
   two; then the whole default pipeline (rendering too) on ``--render-clips`` clips, in clips/s.
   ``--floor-only`` stops there.
1. **Stages** (``--clips`` clips, J = ``--joints`` (64), T = ``--frames`` (256)): the default pipeline run
   inline in one process; clips/s of each stage = its input clips / the summed time of its tasks.
2. **Executors**: the same run with the local process pool (``--workers`` processes) and with a dask
   LocalCluster of as many single-threaded worker processes; wall seconds of the whole run, in the same
   process on the same data, and whether the two outputs are byte-identical.
   Also, per-clip stages only: clips/s of ``Stage.process_row`` (decode, maths, encode; no Parquet I/O) on
   up to ``--row-clips`` rows of each stage's own input, so that the maths is seen apart from the storage.
   With ``--baseline``, both are measured in CPU seconds of the process (clips per core even on a shared,
   loaded machine), each stage run alone (``only=``) for the whole-stage figure.
3. **Baseline** (``--baseline DIR``, a checkout of an older commit, e.g. ``git worktree add DIR <merge-base>``):
   sections 1 and 2 (local pool only) rerun in a child process importing that tree, on the same data in
   the same run, and the ratios printed; ``--rounds N`` alternates the two trees N times and keeps the best
   of each measure (on a shared machine the load changes between runs). Per-clip stages also get the rate
   of their **task path** (``CurationStage.execute`` over every task of the stage's input, then the commit:
   read the shards, decode, process, encode, write, fsync; no planning or markers), and the SHA-256 of each
   tree's clip and decisions tables says whether the outputs are byte-identical. The whole pipeline is
   timed as configured and without ``--pool-without`` (the rendering stages and the review, the stage list
   of the curation-throughput target); ``--stages-without`` leaves them out of the per-stage runs too.
4. **Memory**: peak resident memory (``ru_maxrss`` of a fresh process running the pipeline inline) on
   ``--memory-clips`` (10,000) clips and on a tenth of that (J = 16, T = 64, small clips so that 10k fit the
   disk quickly). Stages stream row groups, so the two peaks should be close, not ten-fold apart.

Run: ``python -m benchmarks.bench_pipeline [--clips N] [--memory-clips N]`` (``--clips 50 --memory-clips
1000`` for a quick pass; ``--clips 2000 --floor-only --rows-per-task 32`` for the curation-throughput target).
Writes ``bench_pipeline.json`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import time
from pathlib import Path

from mobjaverse.shards import shard_files
from mobjaverse.synthetic.defects import make_dataset
from mobjaverse_pipelines import DEFAULT_CONFIG, DaskExecutor, LocalExecutor, Pipeline

log = logging.getLogger("bench_pipeline")

PER_CLIP = ("validate_tree", "prune_zero_weight_leaves", "collapse_pseudo_roots", "merge_static_frames", "standardise")

#: sections 1 and 2 on whatever tree is first on sys.path (the baseline's), as JSON on the last line
TREE_CHILD = """
import json, logging, shutil, sys, time
from pathlib import Path
logging.disable(logging.WARNING)
from mobjaverse.shards import ShardReader
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline
from mobjaverse_pipelines.tasks import stage_class
src, out, rows_per_task, row_clips, workers = Path(sys.argv[1]), Path(sys.argv[2]), *map(int, sys.argv[3:6])
per_clip = sys.argv[6].split(",")
from mobjaverse import synthetic
w0 = time.process_time()
synthetic.make_clip(0, num_joints=4, num_frames=2).world()  # a compiled FK loads here, once per process
warm = time.process_time() - w0
p = Pipeline.from_yaml(DEFAULT_CONFIG)
p.rows_per_task = rows_per_task
p.keep_intermediate = True  # every stage's input stays, for the task-path and process_row measures below
if len(sys.argv) > 8 and sys.argv[8] == "1":  # the rendering stages left out of the per-stage runs too
    p.stages = [s for s in p.stages if s.key not in sys.argv[7].split(",")]
if len(sys.argv) > 9 and sys.argv[9] == "1":  # --pool-only: the whole-pipeline timings alone
    p.stages = []
run = out / "run_inline"
shutil.rmtree(run, ignore_errors=True)
stages = []
for key in p.names:  # one stage at a time, inline: the CPU seconds of this process are that stage's
    c0, w0 = time.process_time(), time.perf_counter()
    v = p.run(src, run, LocalExecutor(1), only=key, progress=False)[key]
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    if "rows_in" in v:
        stages.append({"stage": key, "clips_in": v["rows_in"], "clips_out": v["rows_out"], "seconds": round(wall, 3),
                       "cpu_seconds": round(cpu, 3), "clips_per_s": round(v["rows_in"] / max(wall, 1e-9), 1),
                       "clips_per_cpu_s": round(v["rows_in"] / max(cpu, 1e-9), 1)})
import hashlib
from mobjaverse.tasks import TaskSink
from mobjaverse_pipelines.base import TaskContext
from mobjaverse_pipelines.tasks import CurationStage, make_tasks, stage_spec
digest = hashlib.sha256()
for f in sorted((run / "clips").glob("*.parquet")) + sorted((run / "decisions").glob("*.parquet")):
    digest.update(f.name.encode() + f.read_bytes())
from mobjaverse_pipelines.base import Filter


class KeepAll(Filter):  # the storage floor: a stage that keeps every clip unchanged and computes nothing
    name = "keep_all"

    def keep(self, clip):
        return True


rows_rate, task_rate = {}, {}
dirs = p.stage_dirs(run)
prev = src
floor = [("keep_all", {}, "__main__:KeepAll", dirs[p.stages[0].key])] if p.stages else []  # over validate_tree's
for key, params, impl, inp in [(sc.key, sc.params, stage_spec(sc.key), None) for sc in p.stages] + floor:
    # the task path: read the input shards, process, write and commit the output shards
    if key in per_clip or key == "keep_all":
        prev = prev if inp is None else inp
        scratch = out / "task_path"
        cs = CurationStage(key, params, TaskContext(src, scratch, scratch, prev), impl=impl)
        tasks = make_tasks(prev, rows_per_task)
        best = float("inf")
        for _ in range(2):
            shutil.rmtree(scratch, ignore_errors=True)
            t0, n = time.process_time(), 0
            for t in tasks:
                sink = TaskSink(cs, t)
                n += cs.execute(t, sink, False)["rows_in"]
                sink.commit()
            best = min(best, time.process_time() - t0)
        task_rate[key] = round(n / max(best, 1e-9), 1)
    if inp is None:
        prev = dirs[key]
shutil.rmtree(out / "task_path", ignore_errors=True)
fused = {}
try:  # the fused task path: the per-clip stages as one task (in trees that fuse stages)
    from mobjaverse_pipelines.tasks import SegmentStage
except ImportError:
    SegmentStage = None
if SegmentStage is not None:
    pf = Pipeline(p.stages, rows_per_task)
    seg = next((s for s in pf.segments() if len(s) > 1), None)
    if seg is not None:
        members = [pf.stages[i] for i in seg]
        scratch = out / "fused_path"
        segment = SegmentStage([CurationStage(sc.key, sc.params, TaskContext(src, scratch, scratch / sc.key, src),
                                              impl=stage_spec(sc.key)) for sc in members])
        tasks = make_tasks(src, rows_per_task)
        spent = {}
        best = None
        for _ in range(2):
            shutil.rmtree(scratch, ignore_errors=True)
            spent = {sc.key: 0.0 for sc in members}
            built = []
            real_build = CurationStage.build

            def timed_build(self, _real=real_build):  # each member's own time: its process_row, decode and encode
                st = _real(self)
                inner, key = st.process_row, self.key

                def process_row(row, _inner=inner, _key=key):
                    t = time.process_time()
                    try:
                        return _inner(row)
                    finally:
                        spent[_key] += time.process_time() - t

                st.process_row = process_row  # (a stage with its own process_batch, vlm_filter, counts as storage)
                built.append(st)
                return st

            CurationStage.build = timed_build
            try:
                t0, n, per = time.process_time(), 0, {}
                for t in tasks:
                    sink = TaskSink(segment, t)
                    info = segment.execute(t, sink, False)
                    n += info["rows_in"]
                    for k, c in info["members"].items():
                        per[k] = per.get(k, 0) + c.get("in", 0)
                    sink.commit()
                total = time.process_time() - t0
            finally:
                CurationStage.build = real_build
            if best is None or total < best[0]:
                best = (total, n, per, dict(spent))
        total, n, per, spent = best
        storage = max(total - sum(spent.values()), 0.0)
        fused = {"stages": [sc.key for sc in members], "clips_per_cpu_s": round(n / max(total, 1e-9), 1),
                 "storage_cpu_s_per_clip": round(storage / max(n, 1), 6),
                 "per_stage": {k: round(per[k] / max(spent[k] + storage / len(members), 1e-9), 1) for k in spent}}
        shutil.rmtree(scratch, ignore_errors=True)
prev = src
for sc in p.stages:
    if sc.key in per_clip and (prev / "clips").is_dir():
        reader = ShardReader(prev, "clips")
        rows = [reader.row(i) for i in range(min(row_clips, len(reader)))]
        stage = stage_class(sc.key).from_config(sc.params)
        best = float("inf")
        for _ in range(3):  # best of three passes, in CPU seconds of this process: the machine may be shared
            t0 = time.process_time()
            for r in rows:
                stage.process_row(r)
            best = min(best, time.process_time() - t0)
        rows_rate[sc.key] = round(len(rows) / max(best, 1e-9), 1)
    prev = dirs[sc.key]
pool = out / "run_pool"
walls, cpus = {}, {}
without = [k for k in sys.argv[7].split(",") if k] if len(sys.argv) > 7 else []
runs = [("default", []), ("without " + ",".join(without), without)][: 2 if without else 1]
if len(sys.argv) > 9 and sys.argv[9] == "1" and without:  # --pool-only: the pipeline of the throughput target
    runs = runs[1:]
for label, keys in runs:
    pp = Pipeline.from_yaml(DEFAULT_CONFIG)
    pp.rows_per_task = rows_per_task
    pp.stages = [s for s in pp.stages if s.key not in keys]
    shutil.rmtree(pool, ignore_errors=True)
    import resource

    def cpu_all():  # this process and its reaped children (the pool's workers once it is closed)
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime

    c0, t0 = cpu_all(), time.perf_counter()
    with LocalExecutor(workers) as ex:
        pp.run(src, pool, ex, progress=False)
    walls[label] = round(time.perf_counter() - t0, 2)
    cpus[label] = round(cpu_all() - c0, 2)
    shutil.rmtree(pool, ignore_errors=True)
wall = next(iter(walls.values()))
print(json.dumps({"stages": stages, "process_row": rows_rate, "task_path": task_rate, "fused": fused,
                  "pool_wall_s": round(wall, 2),
                  "pool_walls": walls, "pool_cpu_s": cpus, "outputs_sha256": digest.hexdigest(),
                  "fk_warm_cpu_s": round(warm, 3)}))
"""

MEMORY_CHILD = """
import json, resource, sys
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline
Pipeline.from_yaml(DEFAULT_CONFIG).run(sys.argv[1], sys.argv[2], LocalExecutor(1), progress=False)
print(json.dumps({"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def dataset(out: Path, clips: int, joints: int, frames: int, seed: int) -> Path:
    root = out / f"ingest_n{clips}_j{joints}_t{frames}_s{seed}"
    if not (root / "_complete").exists():
        shutil.rmtree(root, ignore_errors=True)
        t0 = time.perf_counter()
        make_dataset(root, clips, joints, frames, seed=seed, clips_per_shard=1000, row_group_rows=32)
        (root / "_complete").write_text("ok")
        log.info("generated %d clips (J=%d, T=%d) in %.1f s", clips, joints, frames, time.perf_counter() - t0)
    return root


def _outputs(run: Path) -> dict[str, bytes]:
    """Every table of a run (the clip table, decisions, and any intermediate stage table), by relative path."""
    return {
        str(f.relative_to(run)): f.read_bytes()
        for f in sorted(run.rglob("*.parquet"))
        if not any(p.startswith(".") for p in f.relative_to(run).parts)
    }


def _pipeline(rows_per_task: int) -> Pipeline:
    p = Pipeline.from_yaml(DEFAULT_CONFIG)
    p.rows_per_task = rows_per_task
    return p


def bench_stages(src: Path, out: Path, rows_per_task: int) -> list[dict]:
    run = out / "run_inline"
    shutil.rmtree(run, ignore_errors=True)
    summaries = _pipeline(rows_per_task).run(src, run, LocalExecutor(1), progress=False)
    rows = []
    for name, s in summaries.items():
        if "rows_in" not in s:
            continue
        rows.append(
            {
                "stage": name,
                "clips_in": s["rows_in"],
                "clips_out": s["rows_out"],
                "seconds": s["task_seconds"],
                "clips_per_s": round(s["rows_in"] / max(s["task_seconds"], 1e-9), 1),
            }
        )
    return rows


def bench_executors(src: Path, out: Path, workers: int, rows_per_task: int) -> dict:
    res = {}
    for name in ("local", "dask"):
        run = out / f"run_{name}"
        shutil.rmtree(run, ignore_errors=True)
        t0 = time.perf_counter()
        ex = LocalExecutor(workers) if name == "local" else DaskExecutor("local", workers)
        with ex:
            t_start = time.perf_counter() - t0
            _pipeline(rows_per_task).run(src, run, ex, progress=False)
        res[name] = {"wall_s": round(time.perf_counter() - t0, 2), "startup_s": round(t_start, 2)}
    a, b = _outputs(out / "run_local"), _outputs(out / "run_dask")
    # the clip and decisions tables must agree; side tables of the rendering stages (the VLM verdict store's
    # shard names, the asset table bind_textures rewrites) are listed where they differ
    main = [k for k in sorted(a.keys() | b.keys()) if k.split("/")[0] in ("clips", "decisions")]
    res["identical_output"] = bool(main) and all(a.get(k) == b.get(k) for k in main)
    res["other_tables_differing"] = sorted(
        {k.split("/")[0] for k in a.keys() ^ b.keys()} | {k.split("/")[0] for k in a.keys() & b.keys() if a[k] != b[k]}
    )
    return res


def bench_tree(
    tree: Path | None,
    src: Path,
    out: Path,
    rows_per_task: int,
    row_clips: int,
    workers: int,
    pool_without: str = "",
    stages_without: bool = False,
    pool_only: bool = False,
) -> dict:
    """Sections 1 and 2 in a child process with ``tree`` (None: this one) first on the import path."""
    import os

    env = dict(os.environ)
    if tree is not None:
        # the installed names of the folders (pipelines/ -> mobjaverse_pipelines, ...) would resolve to the
        # installed tree: links under those names put the other tree's folders first on the path
        names = out / "_import_names"
        names.mkdir(parents=True, exist_ok=True)
        for folder, name in (("pipelines", "mobjaverse_pipelines"), ("schemas", "mobjaverse_schemas")):
            link = names / name
            if (tree / folder).is_dir() and not link.exists():
                link.symlink_to((tree / folder).resolve(), target_is_directory=True)
        env["PYTHONPATH"] = os.pathsep.join([str(names.resolve()), str(tree.resolve()), env.get("PYTHONPATH", "")])
    out.mkdir(parents=True, exist_ok=True)
    args = [
        str(src),
        str(out),
        str(rows_per_task),
        str(row_clips),
        str(workers),
        ",".join(PER_CLIP),
        pool_without,
        "1" if stages_without else "0",
        "1" if pool_only else "0",
    ]
    r = subprocess.run(
        [sys.executable, "-c", TREE_CHILD, *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=str(tree.resolve()) if tree is not None else None,
    )
    if r.returncode != 0:
        raise RuntimeError(f"the benchmark child for {tree or 'this tree'} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _best(runs: list[dict]) -> dict:
    """Per measure, the best of several runs of :func:`bench_tree` (highest rate, shortest wall time)."""
    out = {
        "stages": [],
        "process_row": {},
        "task_path": {},
        "pool_wall_s": min(r["pool_wall_s"] for r in runs),
        "outputs_sha256": sorted({r["outputs_sha256"] for r in runs}),
        "fk_warm_cpu_s": runs[0]["fk_warm_cpu_s"],
        "pool_walls": {k: min(r["pool_walls"][k] for r in runs) for k in runs[0]["pool_walls"]},
        "pool_cpu_s": {
            k: min(r.get("pool_cpu_s", {}).get(k, float("inf")) for r in runs) for k in runs[0].get("pool_cpu_s", {})
        },
    }
    for k in range(len(runs[0]["stages"])):
        out["stages"].append(max((r["stages"][k] for r in runs), key=lambda x: x.get("clips_per_cpu_s", 0)))
    for part in ("process_row", "task_path"):
        for key in runs[0][part]:
            out[part][key] = max(r[part][key] for r in runs)
    fused = [r["fused"] for r in runs if r.get("fused")]
    out["fused"] = max(fused, key=lambda f: f["clips_per_cpu_s"]) if fused else {}
    return out


def _print_comparison(now: dict, base: dict, clips: int, workers: int) -> None:
    print(
        "\nThis tree against the baseline, same data, same run. Clips per CPU second of the process (per core):"
        " the stage's task path (read shards, process, write and commit shards), the whole stage run alone"
        " (planning, markers and bookkeeping too), and Stage.process_row alone (decode, maths, encode):\n"
    )
    print(
        "| stage | task path, baseline | now | ratio | whole stage, baseline | now | ratio "
        "| process_row, baseline | now | ratio |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    b_st = {r["stage"]: r for r in base["stages"]}

    def cell(b, n):
        return f"| {b} | {n} | {n / b:.1f}x " if b and n else "| | | "

    for r in now["stages"]:
        b = b_st.get(r["stage"])
        if b is None:
            continue
        key = r["stage"]
        tp = cell(base.get("task_path", {}).get(key), now.get("task_path", {}).get(key))
        pr = cell(base["process_row"].get(key), now["process_row"].get(key))
        print(f"| {key} {tp}{cell(b['clips_per_cpu_s'], r['clips_per_cpu_s'])}{pr}|")
    for label, nw in now["pool_walls"].items():
        bw = base["pool_walls"][label]
        print(
            f"\nWhole pipeline ({label}), local pool of {workers} workers, {clips} clips (wall clock): baseline "
            f"{bw} s ({clips / bw:.1f} clips/s), now {nw} s ({clips / nw:.1f} clips/s), {bw / nw:.1f}x"
        )
        bc, nc = base.get("pool_cpu_s", {}).get(label), now.get("pool_cpu_s", {}).get(label)
        if bc and nc:  # CPU seconds of the driver and its workers: what the run costs whatever else shares the cores
            print(
                f"  CPU seconds, driver and workers together: baseline {bc} ({clips / bc:.1f} clips per CPU s), "
                f"now {nc} ({clips / nc:.1f} clips per CPU s), {bc / nc:.1f}x; on {workers} idle cores: "
                f"baseline {workers * clips / bc:.0f}, now {workers * clips / nc:.0f} clips/s at most"
            )
    fb, fn = base.get("task_path", {}).get("keep_all"), now.get("task_path", {}).get("keep_all")
    if fb and fn:
        print(
            f"\nStorage floor (the task path of a stage that keeps every clip and computes nothing): baseline {fb}, "
            f"now {fn} clips per CPU second, {fn / fb:.1f}x"
        )
    for label, tree in (("baseline", base), ("now", now)):
        f = tree.get("fused")
        if f:
            print(
                f"\nFused task path ({label}): {' + '.join(f['stages'])} as one task: {f['clips_per_cpu_s']} clips "
                f"per CPU second through all {len(f['stages'])} stages; storage (read, encode, checksums, write) "
                f"{f['storage_cpu_s_per_clip'] * 1e3:.2f} ms a clip, once. Per stage (its own time plus an equal "
                f"share of the storage), clips per CPU second:\n"
            )
            print("| stage | fused, clips per CPU s | separate task path | ratio |\n|---|---:|---:|---:|")
            for k, v in f["per_stage"].items():
                sep = tree.get("task_path", {}).get(k)
                print(f"| {k} | {v} | {sep or ''} | {f'{v / sep:.1f}x' if sep else ''} |")
    same = now["outputs_sha256"] == base["outputs_sha256"] and len(now["outputs_sha256"]) == 1
    print(
        f"Outputs (the clip and decisions tables of the inline run) byte-identical to the baseline's: {same}; "
        f"compiled FK loaded in {now['fk_warm_cpu_s']} CPU s once per process"
    )


RENDERING = ("vlm_filter", "manual_review", "bind_textures", "render")


def io_floor(src: Path, out: Path) -> float:
    """Wall seconds to read every clip shard of ``src`` and write it again once with pyarrow (LZ4, the input's
    row-group size), in this process: what any pass over the clip table costs at the least."""
    import pyarrow.parquet as pq

    scratch = out / "io_floor"
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    t0 = time.perf_counter()
    for f in shard_files(src, "clips"):
        pf = pq.ParquetFile(f)
        rows = pf.metadata.row_group(0).num_rows if pf.metadata.num_row_groups else None
        pq.write_table(pf.read(use_threads=False), scratch / f.name, compression="lz4", row_group_size=rows)
    wall = time.perf_counter() - t0
    shutil.rmtree(scratch, ignore_errors=True)
    return wall


def bench_floor(
    src: Path, out: Path, workers: int, rows_per_task: int, without: tuple[str, ...], rounds: int, render_src: Path
) -> dict:
    """The curation pipeline without ``without`` (the rendering stages) on the local pool against the I/O floor
    (:func:`io_floor`) of the same shards, alternated ``rounds`` times (best of each), then the whole default
    pipeline (rendering too) on ``render_src``."""
    floors, walls = [], []
    for _ in range(max(1, rounds)):
        floors.append(io_floor(src, out))
        p = _pipeline(rows_per_task)
        p.stages = [s for s in p.stages if s.key not in without]
        run = out / "run_floor"
        shutil.rmtree(run, ignore_errors=True)
        t0 = time.perf_counter()
        with LocalExecutor(workers) as ex:
            p.run(src, run, ex, progress=False)
        walls.append(time.perf_counter() - t0)
        shutil.rmtree(run, ignore_errors=True)
    clips = len_clips(src)
    res = {
        "clips": clips,
        "floor_s": round(min(floors), 3),
        "curation_s": round(min(walls), 3),
        "ratio": round(min(walls) / min(floors), 2),
        "rounds": {"floor_s": [round(x, 3) for x in floors], "curation_s": [round(x, 3) for x in walls]},
    }
    run = out / "run_rendering"
    shutil.rmtree(run, ignore_errors=True)
    t0 = time.perf_counter()
    with LocalExecutor(workers) as ex:
        _pipeline(rows_per_task).run(render_src, run, ex, progress=False)
    res["whole"] = {"clips": len_clips(render_src), "wall_s": round(time.perf_counter() - t0, 2)}
    shutil.rmtree(run, ignore_errors=True)
    return res


def len_clips(root: Path) -> int:
    from mobjaverse.shards import open_shard

    return sum(open_shard(f).metadata.num_rows for f in shard_files(root, "clips"))


def _print_floor(f: dict, workers: int, without: tuple[str, ...]) -> None:
    n, w = f["clips"], f["whole"]
    print(
        f"\nCuration against its I/O floor, {n} clips, best of {len(f['rounds']['floor_s'])} alternated runs:\n\n"
        "| run | seconds | clips/s | x the floor |\n|---|---:|---:|---:|\n"
        f"| I/O floor: read and rewrite the shards once (pyarrow, LZ4, one process) | {f['floor_s']} | "
        f"{n / f['floor_s']:.0f} | 1 |\n"
        f"| the default pipeline without {', '.join(without)}, local pool of {workers} workers | {f['curation_s']} | "
        f"{n / f['curation_s']:.0f} | **{f['ratio']}** |\n"
        f"| the whole default pipeline (rendering too), {w['clips']} clips, local pool of {workers} workers | "
        f"{w['wall_s']} | {w['clips'] / w['wall_s']:.1f} | |"
    )


def bench_memory(out: Path, clips: int, seed: int) -> list[dict]:
    rows = []
    for n in (max(1, clips // 10), clips):
        src = dataset(out, n, 16, 64, seed)
        run = out / f"run_memory_{n}"
        shutil.rmtree(run, ignore_errors=True)
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-c", MEMORY_CHILD, str(src), str(run)], capture_output=True, text=True, check=True
        )
        peak = json.loads(r.stdout.strip().splitlines()[-1])["peak_rss_mb"]
        size = sum(f.stat().st_size for f in shard_files(src, "clips")) / 1e6
        rows.append(
            {
                "clips": n,
                "input_mb": round(size, 1),
                "peak_rss_mb": round(peak, 1),
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )
        shutil.rmtree(run, ignore_errors=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=500, help="clips for the stage and executor runs")
    ap.add_argument("--joints", type=int, default=64)
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--workers", type=int, default=2, help="processes of the local pool and of the dask cluster")
    ap.add_argument("--memory-clips", type=int, default=10_000, help="clips of the memory run (0 skips it)")
    ap.add_argument("--rows-per-task", type=int, default=32, help="task size of the stage and executor runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--row-clips", type=int, default=100, help="rows per stage for the process_row rates")
    ap.add_argument(
        "--baseline", type=Path, default=None, help="a checkout of an older commit to compare with, in the same run"
    )
    ap.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="with --baseline: alternate the two trees this many times and keep each one's best",
    )
    ap.add_argument("--out", type=Path, default=Path("bench_out") / "pipeline")
    ap.add_argument(
        "--pool-without",
        default="vlm_filter,manual_review,bind_textures,render",
        help="with --baseline: also time the whole pipeline without these stages (the stage list of the "
        "curation-throughput target, without the rendering stages)",
    )
    ap.add_argument(
        "--pool-only",
        action="store_true",
        help="with --baseline: time only the whole pipeline of each tree (at larger --clips, where the "
        "per-run costs are spread over more clips), then stop",
    )
    ap.add_argument(
        "--comparison-only",
        action="store_true",
        help="with --baseline: stop after the comparison (skip sections 1, 2 and 4 of this tree)",
    )
    ap.add_argument(
        "--stages-without",
        action="store_true",
        help="with --baseline: leave the --pool-without stages out of the per-stage runs as well "
        "(rendering every clip twice per tree is most of the benchmark's time)",
    )
    ap.add_argument(
        "--floor-only",
        action="store_true",
        help="time only the curation pipeline without the rendering stages against the I/O floor of the same "
        "shards, and the whole default pipeline on --render-clips clips, then stop",
    )
    ap.add_argument(
        "--render-clips", type=int, default=100, help="clips of the whole default pipeline's run (rendering too)"
    )
    args, unknown = ap.parse_known_args(argv)
    if unknown:
        log.info("bench_pipeline ignores %s", unknown)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    log.setLevel(logging.INFO)
    import distributed  # noqa: F401  (configures its loggers on import; quieten them after)

    for name in ["distributed", "mobjaverse_pipelines", *logging.root.manager.loggerDict]:
        if name.startswith(("distributed", "mobjaverse_pipelines")):  # dask sets its loggers to INFO on import
            logging.getLogger(name).setLevel(logging.WARNING)
    args.out.mkdir(parents=True, exist_ok=True)
    src = dataset(args.out, args.clips, args.joints, args.frames, args.seed)
    result: dict = {"clips": args.clips, "joints": args.joints, "frames": args.frames, "workers": args.workers}
    if args.baseline is None:
        render_src = dataset(args.out, args.render_clips, args.joints, args.frames, args.seed)
        result["floor"] = bench_floor(
            src, args.out, args.workers, args.rows_per_task, RENDERING, args.rounds, render_src
        )
        _print_floor(result["floor"], args.workers, RENDERING)
        if args.floor_only:
            (args.out / "bench_pipeline.json").write_text(json.dumps(result, indent=1))
            return 0

    if args.baseline is not None:
        nows, bases = [], []
        for _ in range(max(1, args.rounds)):  # alternated, so that both trees see the same load on average
            nows.append(
                bench_tree(
                    None,
                    src,
                    args.out / "tree_now",
                    args.rows_per_task,
                    args.row_clips,
                    args.workers,
                    args.pool_without,
                    args.stages_without,
                    args.pool_only,
                )
            )
            bases.append(
                bench_tree(
                    args.baseline,
                    src,
                    args.out / "tree_baseline",
                    args.rows_per_task,
                    args.row_clips,
                    args.workers,
                    args.pool_without,
                    args.stages_without,
                    args.pool_only,
                )
            )
        now, base = _best(nows), _best(bases)
        result["comparison"] = {"now": now, "baseline": base, "rounds": {"now": nows, "baseline": bases}}
        _print_comparison(now, base, args.clips, args.workers)
        if args.pool_only or args.comparison_only:
            (args.out / "bench_pipeline.json").write_text(json.dumps(result, indent=1))
            return 0
    result["stages"] = bench_stages(src, args.out, args.rows_per_task)
    print(f"\nStages, one process, {args.clips} clips at J={args.joints}, T={args.frames}:\n")
    print("| stage | clips in | clips out | seconds | clips/s |\n|---|---:|---:|---:|---:|")
    for r in result["stages"]:
        print(f"| {r['stage']} | {r['clips_in']} | {r['clips_out']} | {r['seconds']:.2f} | {r['clips_per_s']} |")

    result["executors"] = ex = bench_executors(src, args.out, args.workers, args.rows_per_task)
    loc, dsk = ex["local"]["wall_s"], ex["dask"]["wall_s"]
    print(
        f"\nWhole pipeline, {args.workers} workers, tasks of {args.rows_per_task} clips: local pool {loc} s, "
        f"dask LocalCluster {dsk} s (cluster start {ex['dask']['startup_s']} s); "
        f"dask/local {dsk / max(loc, 1e-9):.2f}; "
        f"identical clip and decisions tables: {ex['identical_output']}; other tables differing: "
        f"{ex['other_tables_differing'] or 'none'}"
    )

    if args.memory_clips > 0:
        result["memory"] = mem = bench_memory(args.out, args.memory_clips, args.seed)
        print("\nPeak memory, one process (J=16, T=64):\n")
        print("| clips | input MB | peak RSS MB | seconds |\n|---:|---:|---:|---:|")
        for r in mem:
            print(f"| {r['clips']} | {r['input_mb']} | {r['peak_rss_mb']} | {r['wall_s']} |")
        if len(mem) == 2:
            ratio = mem[1]["peak_rss_mb"] / mem[0]["peak_rss_mb"]
            print(f"\npeak ratio {ratio:.2f} for {mem[1]['clips'] // mem[0]['clips']}x the clips")
    (args.out / "bench_pipeline.json").write_text(json.dumps(result, indent=1))
    return 0 if result["executors"]["identical_output"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""Per-file time and memory limits in any thread (mobjaverse/tasks/watchdog.py): a plain thread, dask worker
threads, the pool's worker processes; a file past a limit costs a ``timeout`` / ``out_of_memory`` row and the run
goes on; a reader stuck in one long C call ends its worker, which the driver maps back to that file only."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import pytest

from mobjaverse import readers
from mobjaverse.ingest import IngestOptions, ingest
from mobjaverse.shards import ShardReader
from mobjaverse.tasks import watchdog
from mobjaverse.tasks.watchdog import MemoryLimitExceeded, ReadTimeout, guard


@pytest.fixture
def fake_ext(monkeypatch):
    monkeypatch.setitem(readers.READERS, ".mjv", ("native", "tests.mobjaverse.fake_reader:read_fake"))


def _in_thread(fn):
    out = {}

    def run():
        t0 = time.monotonic()
        try:
            out["value"] = fn()
        except BaseException as e:  # noqa: BLE001  what the watchdog raised is the result
            out["error"] = e
        out["s"] = time.monotonic() - t0

    t = threading.Thread(target=run)
    t.start()
    t.join(60)
    assert not t.is_alive(), "the watchdog did not stop the thread"
    return out


def _forever():
    n = 0
    while True:
        n += 1


def test_time_limit_in_a_plain_thread():
    def work():
        with guard(0.3, label="loop"):
            _forever()

    out = _in_thread(work)
    assert isinstance(out["error"], ReadTimeout) and 0.25 < out["s"] < 5


def test_time_limit_in_the_main_thread_still_interrupts_a_sleep():
    """SIGALRM (main thread, as in a pool worker) interrupts even a blocking C call like sleep; the watchdog
    could not. A SIGALRM handler someone else installed (pytest-timeout's) is left alone: the watchdog is used."""
    import signal

    old = signal.signal(signal.SIGALRM, signal.SIG_DFL)
    try:
        t0 = time.monotonic()
        with pytest.raises(ReadTimeout):
            with guard(0.3):
                time.sleep(20)
        assert time.monotonic() - t0 < 5
        assert signal.getsignal(signal.SIGALRM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGALRM, old)


def test_nothing_is_raised_after_the_block():
    def work():
        for _ in range(20):
            with guard(0.05):
                sum(range(1000))
        time.sleep(0.3)  # a deadline that passes after the block raises nothing
        return "done"

    assert _in_thread(work) == {"value": "done", "s": pytest.approx(0.3, abs=2)}


def test_memory_allowance_in_a_plain_thread():
    import numpy as np

    peak = {}

    def work():
        start = watchdog._rss()
        held = []
        try:
            with guard(memory_mb=200, label="grow"):
                while True:
                    held.append(np.ones(1 << 20))  # 8 MB, touched
                    peak["mb"] = (watchdog._rss() - start) >> 20
        finally:
            held.clear()

    out = _in_thread(work)
    assert isinstance(out["error"], MemoryLimitExceeded)
    assert 190 < peak["mb"] < 1200  # stopped within a few polls of the allowance


def _corpus(root: Path, bad: dict[str, dict], n_good: int = 3) -> None:
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n_good):
        (root / f"good{i}.mjv").write_text(json.dumps({"index": i}))
    for name, spec in bad.items():
        (root / name).write_text(json.dumps(spec))


def _failures(out: Path) -> dict[str, str]:
    return {Path(r["source_path"]).name: r["reason"] for r in ShardReader(out, "failures")}


@pytest.fixture
def threaded_dask():
    pytest.importorskip("distributed")
    from mobjaverse.tasks.executors import DaskExecutor

    with DaskExecutor("local", workers=1, processes=False) as ex:
        yield ex


# an exception raised asynchronously may land in a gc callback of dask's (which reports it and goes on);
# the watchdog raises it again a second later
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_dask_worker_threads_get_time_and_memory_limits(tmp_path, fake_ext, threaded_dask):
    """Readers run in a dask worker thread (not a main thread: no SIGALRM); a slow case of the hostile corpus
    (60k nested Collada nodes, about 1.2 s and 100 MB when read in full) too. One run per limit, each with the
    other far away, so that which limit a file meets first does not depend on the machine's speed or load."""
    from tests.hostile.corpus import CASES

    _corpus(tmp_path / "t", {"stuck.mjv": {"hang": True}})
    _corpus(tmp_path / "m", {"hog.mjv": {"grow": True}})
    slow = next(c for c in CASES if c.name == "dae_nested_nodes_60k")
    for d in ("t", "m"):
        (tmp_path / d / "slow").mkdir()
        slow.make(tmp_path / d / "slow")
    for d, opts, reason in (
        ("t", IngestOptions(native_timeout_s=0.3), "timeout"),
        ("m", IngestOptions(native_memory_mb=16), "out_of_memory"),
    ):
        s = ingest(
            [tmp_path / d], tmp_path / f"out_{d}", executor=threaded_dask, task_size=2, options=opts, progress=False
        )
        assert s.clips == 3, d
        expected = {"stuck.mjv" if d == "t" else "hog.mjv": reason, "a.dae": reason}
        assert _failures(tmp_path / f"out_{d}") == expected


def test_a_neighbours_growth_is_not_blamed_on_a_reader(tmp_path, fake_ext):
    """Two readers in threads of one process (a dask worker with several threads): one grows without bound while
    the other computes. The watchdog cannot tell whose the growth is, so the quiet one is read again alone and
    comes back as a clip; only the grower is ``out_of_memory``."""
    from mobjaverse.ingest import _read_one

    _corpus(tmp_path / "in", {"quiet.mjv": {"spin": 1.5, "index": 7}, "hog.mjv": {"grow": True}})
    opts = IngestOptions(native_timeout_s=30, native_memory_mb=64)
    out = {}

    def read(name):
        out[name] = _read_one(tmp_path / "in" / name, opts)

    quiet = threading.Thread(target=read, args=("quiet.mjv",))
    quiet.start()
    time.sleep(0.2)  # the grower starts while the quiet reader runs
    read("hog.mjv")
    quiet.join(60)
    assert getattr(out["hog.mjv"], "reason", None) == "out_of_memory"
    assert len(getattr(out["quiet.mjv"], "clips", ())) == 1, out["quiet.mjv"]


def test_an_item_alone_waits_for_the_others_and_keeps_new_ones_out():
    events = []
    first_in = threading.Event()

    def item(name, alone, hold):
        with guard(memory_mb=1 << 20, alone=alone):
            events.append(f"{name}+")
            first_in.set()
            time.sleep(hold)
            events.append(f"{name}-")

    a = threading.Thread(target=item, args=("a", False, 0.4))
    a.start()
    first_in.wait(10)
    b = threading.Thread(target=item, args=("b", True, 0.3))  # alone: waits for a
    b.start()
    time.sleep(0.1)
    c = threading.Thread(target=item, args=("c", False, 0.0))  # arrives while b waits: after b
    c.start()
    for t in (a, b, c):
        t.join(10)
    assert events == ["a+", "a-", "b+", "b-", "c+", "c-"]
    with guard(memory_mb=1 << 20):  # nested items of one thread never wait for themselves
        with guard(memory_mb=1 << 20):
            pass
    with guard(memory_mb=1 << 20, alone=True):
        with guard(memory_mb=1 << 20):
            pass


@pytest.mark.parametrize("workers", [1, 2])
def test_pool_workers_memory_limit_on_by_default(tmp_path, fake_ext, workers, monkeypatch):
    """The default allowance (4 GiB) stops an unbounded reader in the pool's worker processes."""
    assert IngestOptions().native_memory_mb == 4096
    monkeypatch.setattr(watchdog, "POLL_S", 0.02)
    _corpus(tmp_path / "in", {"hog.mjv": {"grow": True}})
    s = ingest([tmp_path / "in"], tmp_path / "out", workers=workers, task_size=2, progress=False)
    assert s.clips == 3 and _failures(tmp_path / "out") == {"hog.mjv": "out_of_memory"}


def test_uninterruptible_reader_ends_its_worker_and_costs_its_file_only(tmp_path, fake_ext, monkeypatch):
    """One long C call holding 300 MB, then sleeping: the exception cannot land, so the worker exits with the
    out-of-memory code; the task is retried, then run one file per process, and only that file fails."""
    monkeypatch.setattr(watchdog, "GRACE_S", 0.5)  # forked workers inherit it
    _corpus(tmp_path / "in", {"held.mjv": {"hold": 300}, "nap.mjv": {"sleep": 600}})
    opts = IngestOptions(native_timeout_s=0.5, native_memory_mb=128)
    t0 = time.monotonic()
    s = ingest([tmp_path / "in"], tmp_path / "out", workers=2, task_size=5, options=opts, progress=False)
    assert s.clips == 3
    assert _failures(tmp_path / "out") == {"held.mjv": "out_of_memory", "nap.mjv": "timeout"}
    assert time.monotonic() - t0 < 60


def test_exit_codes_map_to_reasons():
    assert watchdog.reason_for_exit(watchdog.OOM_EXIT) == "out_of_memory"
    assert watchdog.reason_for_exit(watchdog.TIMEOUT_EXIT) == "timeout"
    assert watchdog.reason_for_exit(-9) is None and watchdog.reason_for_exit(1) is None
    assert os.getpid() > 0


def _sleep_in_a_thread_under_a_limit() -> str:
    def work():
        with guard(0.3):
            time.sleep(600)  # one C call: the exception raised into the thread cannot land

    t = threading.Thread(target=work, daemon=True)
    t.start()
    t.join(120)
    return "returned"


def test_uninterruptible_timeout_ends_an_isolated_worker_with_the_timeout_code(monkeypatch):
    from mobjaverse.tasks.isolate import WorkerCrashed, call_isolated

    monkeypatch.setattr(watchdog, "GRACE_S", 0.5)
    t0 = time.monotonic()
    with pytest.raises(WorkerCrashed) as e:
        call_isolated(_sleep_in_a_thread_under_a_limit)
    assert e.value.exitcode == watchdog.TIMEOUT_EXIT and time.monotonic() - t0 < 30
    assert call_isolated(sum, [1, 2]) == 3  # and an item that returns comes back
    with pytest.raises(ZeroDivisionError):
        call_isolated(divmod, 1, 0)


def test_dask_worker_processes_limit_real_readers(tmp_path):
    """The executor ``--scheduler local`` really uses (worker processes, tasks in their threads), on a slow case
    of the hostile corpus read by the native Collada reader: past 1 s it is a ``timeout``; under a 16 MB
    allowance it is ``out_of_memory``; the good files are read both times."""
    pytest.importorskip("distributed")
    from mobjaverse import synthetic
    from mobjaverse.tasks.executors import DaskExecutor
    from mobjaverse.writers.gltf import write_gltf
    from tests.hostile.corpus import CASES

    src = tmp_path / "in"
    (src / "slow").mkdir(parents=True)
    next(c for c in CASES if c.name == "dae_nested_nodes_60k").make(src / "slow")
    for k in range(2):
        clip = synthetic.make_clip(k, num_joints=6, num_frames=10)
        write_gltf(clip, src / f"g{k}.glb", synthetic.make_asset(clip))
    with DaskExecutor("local", workers=1) as ex:
        for name, opts, reason in (
            ("t", IngestOptions(native_timeout_s=1.0), "timeout"),
            ("m", IngestOptions(native_memory_mb=16), "out_of_memory"),
        ):
            s = ingest([src], tmp_path / name, executor=ex, task_size=3, options=opts, progress=False)
            assert s.clips == 2 and _failures(tmp_path / name) == {"a.dae": reason}, name


def test_cli_limits(tmp_path, fake_ext, capsys):
    from mobjaverse.cli import main

    _corpus(tmp_path / "in", {"stuck.mjv": {"hang": True}, "hog.mjv": {"grow": True}}, n_good=2)
    out = tmp_path / "out"
    assert (
        main(
            [
                "ingest",
                str(tmp_path / "in"),
                "--out",
                str(out),
                "-q",
                "--workers",
                "1",
                "--native-timeout",
                "2",
                "--native-memory-mb",
                "64",
            ]
        )
        == 0
    )
    assert _failures(out) == {"stuck.mjv": "timeout", "hog.mjv": "out_of_memory"}
    for bad in (["--native-timeout", "-1"], ["--native-memory-mb", "x"]):
        with pytest.raises(SystemExit) as e:
            main(["ingest", str(tmp_path / "in"), "--out", str(tmp_path / "o2"), *bad])
        assert e.value.code == 2
    assert "no limit" in capsys.readouterr().err

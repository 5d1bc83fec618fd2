"""Kill storms: SIGKILL only the main process of a run at random moments, restart it at once, many times.

The pool workers are not signalled: they must die with their parent (``die_with_parent``), and the next run
must neither trip over what the killed one left nor trust a damaged output. :func:`storm` checks after
every kill that no process the killed run started outlives it.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import psutil

REPO = Path(__file__).resolve().parents[1]


@dataclass
class StormLog:
    kills: int = 0
    mid_work: int = 0  # kills that hit a run with some but not all of its work done
    progress: list[int] = field(default_factory=list)
    orphans: list[int] = field(default_factory=list)


def start(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=REPO,
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _descendants(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.Error:
        return []


def storm(
    args: list[str], kills: int, progress: Callable[[], int], total: int, jitter: float = 0.5, seed: int = 0
) -> StormLog:
    """Start ``args``, SIGKILL its main process mid-work, restart it at once; ``kills`` times.

    Kill points are chosen by progress, not by the clock, so the storm tests the same thing on a loaded
    laptop and an idle CI machine: ``kills`` distinct marker counts in ``[0, total)`` are drawn and sorted,
    and attempt ``k`` is killed a random ``uniform(0, jitter)`` seconds after the run (with its worker
    processes up) has reached count ``k`` -- between two markers, inside a task, or while committing one.
    ``progress()`` counts finished units of work (markers); ``total`` is how many the run has.
    """
    rng = random.Random(seed)
    targets = sorted(rng.sample(range(total), min(kills, total)))
    log = StormLog()
    for target in targets:
        proc = start(args)
        t0 = time.monotonic()
        kids: list[psutil.Process] = []
        while proc.poll() is None and time.monotonic() - t0 < 300:
            kids = _descendants(proc.pid) or kids
            if kids and progress() >= target:
                break
            time.sleep(0.01)
        deadline = time.monotonic() + rng.uniform(0, jitter)
        while time.monotonic() < deadline and proc.poll() is None:
            kids = _descendants(proc.pid) or kids
            time.sleep(0.01)
        if proc.poll() is not None:  # finished (or failed) before the kill
            err = proc.stderr.read().decode(errors="replace")
            assert proc.returncode == 0, f"run failed during the storm: {err[-3000:]}"
            continue
        kids = _descendants(proc.pid) or kids
        done = progress()
        os.kill(proc.pid, signal.SIGKILL)  # the main process only, never its group
        proc.wait()
        log.kills += 1
        log.progress.append(done)
        log.mid_work += 0 < done < total
        t1 = time.monotonic()
        alive = [k for k in kids if _alive(k)]
        while alive and time.monotonic() - t1 < 5.0:
            time.sleep(0.05)
            alive = [k for k in alive if _alive(k)]
        log.orphans += [k.pid for k in alive]
        for k in alive:  # do not leave them running whatever the assertion says
            try:
                k.kill()
            except psutil.Error:
                pass
    return log


def _alive(p: psutil.Process) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def finish(args: list[str], timeout: float = 300) -> None:
    proc = start(args)
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    assert rc == 0, proc.stderr.read().decode(errors="replace")[-3000:]


#: tables that record when they were made: the VLM verdict cache (time of each answer, a file per write) and
#: the bound asset table (the binding's time); compared across independent runs only with ``timed=False``
TIMED = ("vlm_verdicts/", "assets/")


def data_files(root: Path, timed: bool = True) -> dict[str, bytes]:
    """Every Parquet file under ``root`` that is not hidden, by relative path, with its bytes (the verdict
    cache never: it is a cache; ``timed=False`` also leaves out the other tables of :data:`TIMED`)."""
    skip = TIMED if not timed else TIMED[:1]
    return {
        str(f.relative_to(root)): f.read_bytes()
        for f in sorted(root.rglob("*.parquet"))
        if not any(part.startswith(".") for part in f.relative_to(root).parts)
        and not str(f.relative_to(root)).startswith(skip)
    }


def hidden_files(root: Path) -> list[str]:
    return [str(p.relative_to(root)) for p in root.rglob(".*") if p.is_file()]

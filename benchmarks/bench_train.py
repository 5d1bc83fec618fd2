"""Training throughput of the Graph CVAE on the CPU, this tree against a baseline revision, in one run.

    python benchmarks/bench_train.py [--config smoke] [--steps 40] [--rounds 3] [--threads 1] [--baseline REV]
                                     [--compile]

Writes a small generated shard folder to a temporary directory and measures the cost of one training step
through the real loop (``topocap_model.train.train``: data loading, forward, loss, backward, clipping,
AdamW, EMA) for two versions of ``topocap_model``: this tree, and ``--baseline`` (default
:data:`BASELINE`, the commit before the training-step work; extracted with ``git archive``). Each version
runs in its own subprocess, alternately for ``--rounds`` rounds, and the fastest round of each counts, so
that load from other processes on a shared machine hurts both sides alike. A step's cost is the
difference between a run of ``--warmup + --steps`` steps and one of ``--warmup`` steps (start-up cancels
out), in process CPU time (robust to waiting for the CPU) and in wall time. Prints samples/s of both and
their ratio. ``--baseline none`` (or no git) measures this tree alone. ``--compile`` measures this tree also
with ``train.compile=true`` (the compiled forward + loss): its first run compiles every joint bucket the
batches reach (reported as the compile time, process and compiler-worker CPU time) before the timed runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The last commit before the training-step work (level-loop FK in the loss, quaternion IK, per-tensor AdamW).
BASELINE = "b58476d"


def _config_path(name: str) -> Path:
    p = Path(name)
    return p if p.is_file() else ROOT / "topocap_model" / "configs" / f"{name.removesuffix('.yaml')}.yaml"


def child(a) -> None:
    """Measure the ``topocap_model`` first on ``sys.path``; print one JSON line."""
    import torch

    from topocap_model.cvae import GraphCVAE
    from topocap_model.train import load_config, train

    torch.set_num_threads(a.threads)
    mcfg, tcfg = load_config(_config_path(a.config))
    tcfg = replace(tcfg, log_every=10**9, ckpt_every=10**9, max_minutes=None)
    if a.compiled:
        tcfg = replace(tcfg, compile=True)

    def run(steps: int, tmp: str) -> tuple[float, float]:
        c0, w0 = time.process_time(), time.perf_counter()
        train(a.data, mcfg, replace(tcfg, steps=steps), Path(tmp) / f"run{steps}", progress=False)
        return time.process_time() - c0, time.perf_counter() - w0

    def all_cpu() -> float:  # this process and its finished children (the compiler's workers)
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime

    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(Path(tmp) / "inductor"))
        c0 = all_cpu()
        run(30 if a.compiled else 2, tmp)  # first-call costs (imports, allocator, compiling) outside the timed runs
        first = all_cpu() - c0
        c1, w1 = run(a.warmup, tmp)
        c2, w2 = run(a.warmup + a.steps, tmp)
    params = sum(p.numel() for p in GraphCVAE(mcfg).parameters())
    print(json.dumps({"cpu_s": (c2 - c1) / a.steps, "wall_s": (w2 - w1) / a.steps, "batch": tcfg.batch_size,
                      "window": tcfg.window, "params": params, "first_cpu_s": first}))  # fmt: skip


def _measure(tree: Path | None, a, data: Path, compiled: bool = False) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(a.threads))
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in (tree, ROOT) if p is not None)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--data", str(data),
           "--config", str(_config_path(a.config)), "--steps", str(a.steps), "--warmup", str(a.warmup),
           "--threads", str(a.threads)] + (["--compiled"] if compiled else [])  # fmt: skip
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    return json.loads(out.strip().splitlines()[-1])


def _extract(rev: str, dest: Path) -> Path | None:
    """``topocap_model`` of revision ``rev`` under ``dest`` (None when git or the revision is unavailable)."""
    try:
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "topocap_model"], check=True,
                             capture_output=True).stdout  # fmt: skip
        subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"baseline {rev}: not available ({e}); measuring this tree only")
        return None
    return dest


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", default="smoke", help="packaged config name or YAML path")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--baseline", default=BASELINE, help="git revision to compare with ('none': skip)")
    ap.add_argument("--compile", action="store_true", help="also measure this tree with train.compile=true")
    ap.add_argument("--compiled", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, help=argparse.SUPPRESS)
    a, _ = ap.parse_known_args(argv)  # run_all passes its extra arguments to every benchmark
    if a.child:
        return child(a)
    sys.path.insert(0, str(ROOT))
    from topocap_model.experiments.synthetic_data import write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "data", clips_per_topology=6, frames=64)
        base = None if a.baseline == "none" else _extract(a.baseline, Path(tmp))
        sides = {"this tree": (None, False)} | ({"this tree, compiled": (None, True)} if a.compile else {})
        sides |= {f"baseline {a.baseline}": (base, False)} if base is not None else {}
        best: dict[str, dict] = {}
        for _ in range(a.rounds):
            for name, (tree, compiled) in list(sides.items()):
                try:
                    r = _measure(tree, a, data, compiled)
                except subprocess.CalledProcessError as e:
                    if tree is None:
                        raise
                    tail = (e.stderr or "").strip().splitlines()[-1:]
                    print(f"{name}: does not run against this tree's library ({tail}); measuring this tree only")
                    del sides[name]
                    best.pop(name, None)
                    continue
                if name not in best or r["cpu_s"] < best[name]["cpu_s"]:
                    best[name] = r
    first = next(iter(best.values()))
    print(f"config {a.config}: {first['params'] / 1e3:.1f}k parameters, batch {first['batch']} x window "
          f"{first['window']}, {a.threads} thread(s); best of {a.rounds} rounds of {a.steps} steps")  # fmt: skip
    for name, r in best.items():
        print(f"{name:>20}: {r['batch'] / r['cpu_s']:7.1f} samples/s CPU time ({r['cpu_s'] * 1e3:6.1f} ms/step), "
              f"{r['batch'] / r['wall_s']:7.1f} samples/s wall ({r['wall_s'] * 1e3:6.1f} ms/step)")  # fmt: skip
    if "this tree, compiled" in best:
        first = best["this tree, compiled"]["first_cpu_s"]
        print(f"compiling (first 30 steps, process + finished compiler workers): {first:.0f} CPU-s")
    old = best.get(f"baseline {a.baseline}")
    for name in ("this tree", "this tree, compiled"):
        if old is not None and name in best:
            new = best[name]
            print(f"speed-up of {name}: {old['cpu_s'] / new['cpu_s']:.2f}x (CPU time), "
                  f"{old['wall_s'] / new['wall_s']:.2f}x (wall)")  # fmt: skip


if __name__ == "__main__":
    main()

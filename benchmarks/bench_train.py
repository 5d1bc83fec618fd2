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
with ``model.compile=true`` (the compiled forward + loss): its first run compiles every joint bucket the
batches reach (reported as the compile time, process and compiler-worker CPU time) before the timed runs.

    python benchmarks/bench_train.py --model flow [--config flow_smoke] [--encoders builtin keypoints joints]
                                     [--image-size 64] [KEY=VALUE ...]

measures the flow model's training step instead, one side per visual encoder (:data:`ENCODERS`), each against
the first: the generated clips get placeholder videos with cameras
(:mod:`experiments.placeholder_videos`; the frames' content does not change a step's cost) and a
CVAE trained for a few steps (the flow model only reads it), and every side trains on the README's stage II
model overrides (:data:`FLOW_OVERRIDES`) plus its encoder's and any ``KEY=VALUE`` given.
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
#: The README's stage II command's model overrides (64 px frames), shared by every flow side.
FLOW_OVERRIDES = ["model.preset=smoke", "model.grid=4", "model.w_aux=1.0", "model.w_aux_pos=1.0"]
#: ``--model flow``'s sides: name -> (label, overrides). The built-in and keypoint encoders as in the eleventh
#: round of docs/topocap.md (a depth-3 backbone); ``joints`` reads the true 2D joints (the diagnostic).
ENCODERS = {
    "builtin": ("built-in encoder", ["model.encoder_depth=3"]),
    "keypoints": ("keypoint encoder", ["model.encoder=keypoints", "model.w_keypoints=10", "model.encoder_depth=3"]),
    "joints": ("true 2D joints", ["model.encoder=joints"]),
}


def _config_path(name: str) -> Path:
    p = Path(name)
    return p if p.is_file() else ROOT / "topocap_model" / "configs" / f"{name.removesuffix('.yaml')}.yaml"


def child(a) -> None:
    """Measure the ``topocap_model`` first on ``sys.path``; print one JSON line."""
    import torch

    from topocap_model.train import load_config, train

    torch.set_num_threads(a.threads)
    if a.model == "cvae":  # the one-argument form, which the baseline revision has too
        mcfg, tcfg = load_config(_config_path(a.config))
    else:
        mcfg, tcfg = load_config(_config_path(a.config), a.model, a.override)
    tcfg = replace(tcfg, log_every=10**9, ckpt_every=10**9, max_minutes=None)
    if a.compiled:  # a model option (model.compile) in this tree, a train option in older ones
        if hasattr(tcfg, "compile"):
            tcfg = replace(tcfg, compile=True)
        else:
            mcfg = replace(mcfg, compile=True)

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
    params = _trainable_parameters(a.model, mcfg)
    print(
        json.dumps(
            {
                "cpu_s": (c2 - c1) / a.steps,
                "wall_s": (w2 - w1) / a.steps,
                "batch": tcfg.batch_size,
                "window": tcfg.window,
                "params": params,
                "first_cpu_s": first,
            }
        )
    )


def _trainable_parameters(model: str, mcfg) -> int:
    if model == "cvae":
        from topocap_model.cvae import GraphCVAE

        net = GraphCVAE(mcfg)
    else:
        from topocap_model import registry

        net = registry.get(model).build(mcfg)
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def _measure(tree: Path | None, a, data: Path, compiled: bool = False, overrides: list[str] = ()) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(a.threads))
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in (tree, ROOT) if p is not None)
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        "--data",
        str(data),
        "--config",
        str(_config_path(a.config)),
        "--steps",
        str(a.steps),
        "--warmup",
        str(a.warmup),
        "--threads",
        str(a.threads),
        "--model",
        a.model,
    ] + (["--compiled"] if compiled else [])
    cmd += [f"--override={o}" for o in overrides]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    return json.loads(out.strip().splitlines()[-1])


def _extract(rev: str, dest: Path) -> Path | None:
    """``topocap_model`` of revision ``rev`` under ``dest`` (None when git or the revision is unavailable)."""
    try:
        tar = subprocess.run(
            ["git", "-C", str(ROOT), "archive", rev, "topocap_model"], check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"baseline {rev}: not available ({e}); measuring this tree only")
        return None
    return dest


def _flow_sides(a, data: Path, tmp: Path, extra: list[str]) -> dict:
    """``--model flow``: placeholder videos and a briefly trained CVAE for ``data``; one side per encoder."""
    import torch

    from experiments.placeholder_videos import write_placeholder_videos
    from topocap_model.train import load_config, train

    torch.set_num_threads(a.threads)
    write_placeholder_videos(data, size=a.image_size, camera=True)
    mcfg, tcfg = load_config(_config_path("smoke"))
    cvae = tmp / "cvae"
    train(data, mcfg, replace(tcfg, steps=10, log_every=10**9, ckpt_every=10**9), cvae, progress=False)
    common = [*FLOW_OVERRIDES, f"model.image_size={a.image_size}", f"model.cvae_checkpoint={cvae}", *extra]
    return {ENCODERS[e][0]: (None, False, [*common, *ENCODERS[e][1]]) for e in a.encoders}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", choices=("cvae", "flow"), default="cvae", help="whose training step to measure")
    ap.add_argument("--config", help="packaged config name or YAML path (default: smoke, flow_smoke)")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--baseline", default=BASELINE, help="git revision to compare with ('none': skip; cvae only)")
    ap.add_argument("--compile", action="store_true", help="also measure this tree with model.compile=true")
    ap.add_argument(
        "--encoders",
        nargs="+",
        default=list(ENCODERS),
        metavar="NAME",
        help=f"--model flow: the encoders, the first the reference ({', '.join(ENCODERS)})",
    )
    ap.add_argument("--image-size", type=int, default=64, help="--model flow: the videos' frame size in pixels")
    ap.add_argument("--compiled", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--override", action="append", default=[], help=argparse.SUPPRESS)
    a, extra = ap.parse_known_args(argv)  # run_all passes its extra arguments to every benchmark
    a.config = a.config or ("smoke" if a.model == "cvae" else "flow_smoke")
    if a.child:
        return child(a)
    if a.model == "flow" and a.compile:
        ap.error("--compile: only the CVAE has a compiled training step")
    if a.model == "flow" and any(e not in ENCODERS for e in a.encoders):
        ap.error(f"--encoders: unknown {[e for e in a.encoders if e not in ENCODERS]}; known: {', '.join(ENCODERS)}")
    sys.path.insert(0, str(ROOT))
    from mobjaverse.synthetic.topologies import write_dataset

    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "data", clips_per_topology=6, frames=64)
        if a.model == "flow":
            overrides = [x for x in extra if "=" in x and not x.startswith("-")]
            sides = _flow_sides(a, data, Path(tmp), overrides)
        else:
            base = None if a.baseline == "none" else _extract(a.baseline, Path(tmp))
            sides = {"this tree": (None, False, [])}
            sides |= {"this tree, compiled": (None, True, [])} if a.compile else {}
            sides |= {f"baseline {a.baseline}": (base, False, [])} if base is not None else {}
        best: dict[str, dict] = {}
        for _ in range(a.rounds):
            for name, (tree, compiled, overrides) in list(sides.items()):
                try:
                    r = _measure(tree, a, data, compiled, overrides)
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
    print(
        f"{a.model}, config {a.config}: batch {first['batch']} x window {first['window']}, {a.threads} thread(s); "
        f"best of {a.rounds} rounds of {a.steps} steps"
    )
    for name, r in best.items():
        print(
            f"{name:>20}: {r['batch'] / r['cpu_s']:7.1f} samples/s CPU time ({r['cpu_s'] * 1e3:6.1f} ms/step), "
            f"{r['batch'] / r['wall_s']:7.1f} samples/s wall ({r['wall_s'] * 1e3:6.1f} ms/step), "
            f"{r['params'] / 1e3:.1f}k trainable parameters"
        )
    if "this tree, compiled" in best:
        first = best["this tree, compiled"]["first_cpu_s"]
        print(f"compiling (first 30 steps, process + finished compiler workers): {first:.0f} CPU-s")
    if a.model == "flow":
        ref_name, ref = next(iter(best.items()))
        for name, r in list(best.items())[1:]:
            print(
                f"cost of a step with the {name}: {r['cpu_s'] / ref['cpu_s']:.2f}x the {ref_name}'s (CPU time), "
                f"{r['wall_s'] / ref['wall_s']:.2f}x (wall)"
            )
        return
    old = best.get(f"baseline {a.baseline}")
    for name in ("this tree", "this tree, compiled"):
        if old is not None and name in best:
            new = best[name]
            print(
                f"speed-up of {name}: {old['cpu_s'] / new['cpu_s']:.2f}x (CPU time), "
                f"{old['wall_s'] / new['wall_s']:.2f}x (wall)"
            )


if __name__ == "__main__":
    main()

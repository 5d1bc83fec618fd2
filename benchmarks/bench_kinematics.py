"""Batched elastic FK on the CPU: depth-level FK vs a per-joint loop vs the memory-traffic bound.

    python benchmarks/bench_kinematics.py [--batch 128 --frames 128 --joints 64 --threads 1]

Prints joint-frames per second (B·T·J per second) of ``topocap_model.kinematics.forward`` (forward only,
no autograd), of the per-joint reference loop and of the IK, for a creature-like skeleton (depth ~12) and
a random deep one, and their ratios to the memory-traffic bound: the measured bandwidth of a large copy
and of a large add, divided by the bytes FK must move per joint-frame (read r and o, write m* and p*:
(4 + 3 + 4 + 3) · 4 = 56 bytes in float32).
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from mobjaverse import synthetic
from topocap_model import kinematics as K
from topocap_model import rotations as R

from .timing import best_time

BYTES_PER_JOINT_FRAME = (4 + 3 + 4 + 3) * 4


def bandwidth(n_bytes: int = 256 << 20, repeat: int = 5) -> dict[str, float]:
    """Bytes moved per second by a large copy (read + write) and add (2 reads + write), into existing buffers."""
    n = n_bytes // 4
    x, y, z = torch.rand(n), torch.rand(n), torch.empty(n)
    copy = best_time(lambda: z.copy_(x), repeat)
    add = best_time(lambda: torch.add(x, y, out=z), repeat)
    return {"copy": 2 * n * 4 / copy, "add": 3 * n * 4 / add}


def skeletons(kind: str, b: int, j: int, rng) -> torch.Tensor:
    if kind == "creature":
        p = synthetic.creature_parents(legs=6, spine=8, leg_len=6, tail=8, head=4)[:j]
        p = np.pad(p, (0, j - len(p)), constant_values=-1)  # padded joints, as a collated batch has
        return torch.tensor(np.stack([p] * b).astype(np.int64))
    return torch.tensor(np.stack([synthetic.random_parents(j, rng) for _ in range(b)]).astype(np.int64))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--frames", type=int, default=128)
    ap.add_argument("--joints", type=int, default=64)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads (default: all cores)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--skip-loop", action="store_true", help="skip the (slow) per-joint loop")
    ap.add_argument(
        "--no-compile",
        dest="compile",
        action="store_false",
        help="skip the torch.compile level step (timed by default; compiling takes tens of seconds)",
    )
    a, _ = ap.parse_known_args(argv)  # run_all passes its extra arguments to every benchmark
    torch.set_num_threads(a.threads)
    b, t, j = a.batch, a.frames, a.joints
    jf = b * t * j
    bw = bandwidth()
    bound = {k: v / BYTES_PER_JOINT_FRAME for k, v in bw.items()}
    print(f"B={b} T={t} J={j} (B*T={b * t}), {a.threads} thread(s), float32")
    print(
        f"memory bandwidth: copy {bw['copy'] / 1e9:.1f} GB/s, add {bw['add'] / 1e9:.1f} GB/s -> bound "
        f"{bound['copy'] / 1e6:.0f} / {bound['add'] / 1e6:.0f} M joint-frames/s at {BYTES_PER_JOINT_FRAME} B each"
    )
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for kind in ("creature", "random"):
            par = skeletons(kind, b, j, rng)
            plan = K.level_plan(par)
            rr = R.normalize(torch.randn(b, j, 4))
            rp = torch.randn(b, j, 3)
            rot = R.normalize(torch.randn(b, t, j, 4))
            off = torch.randn(b, t, j, 3) * 0.01
            fk = best_time(lambda: K.forward(par, rr, rp, rot, off, plan=plan), a.repeat)  # noqa: B023
            fk_plan = best_time(lambda: K.forward(par, rr, rp, rot, off), a.repeat)  # noqa: B023
            gr, gp = K.forward(par, rr, rp, rot, off, plan=plan)
            gr, gp = gr.contiguous(), gp.contiguous()
            ik = best_time(lambda: K.inverse(par, rr, rp, gr, gp), a.repeat)  # noqa: B023
            rate = jf / fk
            print(f"[{kind}: {plan.num_levels} depth levels]")
            print(
                f"  level FK        {rate / 1e6:8.1f} M jf/s  ({fk * 1e3:.1f} ms; "
                f"{jf / fk_plan / 1e6:.1f} M jf/s including the level plan)"
                f"  = {rate / bound['copy']:.2f} of copy bound, {rate / bound['add']:.2f} of add bound"
            )
            print(f"  IK              {jf / ik / 1e6:8.1f} M jf/s")
            if not a.skip_loop:
                loop = best_time(lambda: K.forward_per_joint(par, rr, rp, rot, off), max(1, a.repeat // 3))  # noqa: B023
                print(f"  per-joint loop  {jf / loop / 1e6:8.1f} M jf/s  -> level FK is {loop / fk:.1f}x faster")
            target = 20e6
            verdict = f"eager {'met' if rate >= target else 'NOT met'}"
            if a.compile:
                K.forward(par, rr, rp, rot, off, plan=plan, compile=True)  # compile outside the timing
                fkc = best_time(lambda: K.forward(par, rr, rp, rot, off, plan=plan, compile=True), a.repeat)  # noqa: B023
                rc = jf / fkc
                print(f"  compiled FK     {rc / 1e6:8.1f} M jf/s  = {rc / bound['copy']:.2f} of copy bound")
                verdict += f", compiled {'met' if rc >= target else 'NOT met'}"
            print(f"  target >= {target / 1e6:.0f} M jf/s: {verdict}")


if __name__ == "__main__":
    main()

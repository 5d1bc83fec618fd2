"""The compiled FK (numba) gives the numpy FK's results bit for bit, and is used only where it may be."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse import kinematics, kinematics_jit, quat, synthetic

pytest.importorskip("numba")

RNG = np.random.default_rng(7)


def _both(monkeypatch, *args):
    monkeypatch.delenv("MOBJAVERSE_NO_JIT", raising=False)
    assert kinematics_jit.kernel() is not None
    fast = kinematics.forward(*args)
    monkeypatch.setenv("MOBJAVERSE_NO_JIT", "1")
    assert kinematics_jit.kernel() is None
    slow = kinematics.forward(*args)
    monkeypatch.delenv("MOBJAVERSE_NO_JIT")
    return fast, slow


def _same_bits(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype and a.strides == b.strides
    assert a.tobytes() == b.tobytes()  # bit for bit, signed zeros included


@pytest.mark.parametrize(("joints", "frames"), [(2, 1), (17, 33), (64, 256)])
def test_compiled_fk_is_bit_identical(monkeypatch, joints, frames):
    for i in range(3):
        c = synthetic.make_clip(i, num_joints=joints, num_frames=frames, seed=joints)
        s, m = c.skeleton, c.motion
        # large random elastic offsets and far-from-rest rotations: every term of the equations matters
        off = RNG.normal(scale=0.3, size=m.offsets.shape).astype(np.float32)
        rot = quat.normalize(RNG.normal(size=m.rotations.shape)).astype(np.float32)
        for args in [
            (s.parents, s.rest_rotations, s.rest_positions, m.rotations, m.offsets),
            (s.parents, s.rest_rotations, s.rest_positions, rot, off),
            (s.parents, s.rest_rotations, s.rest_positions, rot, None),
            (s.parents, s.rest_rotations, s.rest_positions, rot[0], off[0]),
        ]:
            (fq, fp), (sq, sp) = _both(monkeypatch, *args)
            _same_bits(fq, sq)
            _same_bits(fp, sp)


def test_without_numba_forward_runs_in_numpy(monkeypatch):
    """numba missing (the ``fast`` extra not installed): the kernel is None and FK still works, in numpy."""
    c = synthetic.make_clip(0, num_joints=9, num_frames=5)
    s, m = c.skeleton, c.motion
    want = kinematics.forward(s.parents, s.rest_rotations, s.rest_positions, m.rotations, m.offsets)
    monkeypatch.setattr(kinematics_jit, "_KERNEL", False)
    assert kinematics_jit.kernel() is None
    got = kinematics.forward(s.parents, s.rest_rotations, s.rest_positions, m.rotations, m.offsets)
    _same_bits(got[0], want[0])
    _same_bits(got[1], want[1])

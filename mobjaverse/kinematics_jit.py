"""Compiled elastic forward kinematics (numba), bit-identical to the numpy path of :func:`kinematics.forward`.

The numpy FK loops over the depth levels of the tree and spends most of its time in the call overhead of
small array operations (about 3 ms a clip at J = 64, T = 256). This kernel runs the same equations joint by
joint and frame by frame, in the same order of floating-point operations: every value is the product and
sum of the same float64 operands, evaluated left to right exactly as the numpy expressions are, and numba
compiles without ``fastmath`` (no reassociation, no fused multiply-add), so each result is the same double.
``tests/mobjaverse/test_kinematics_jit.py`` checks the equality bit for bit.

numba is optional (the ``fast`` extra). Without it, or with ``MOBJAVERSE_NO_JIT=1`` in the environment,
:func:`kernel` returns None and :func:`kinematics.forward` uses numpy. The compiled code is cached on disk
(numba's ``cache=True``), so a fresh worker process loads it instead of compiling again.
"""

from __future__ import annotations

import logging
import os

import numpy as np

log = logging.getLogger(__name__)

_KERNEL: object = None  # None: not tried yet; False: unavailable; else the compiled function


def _build(cache: bool = True):
    import numba

    @numba.njit(cache=cache, nogil=True)
    def compose(parents, c, bone, rot, off, has_off, gq, gp):  # pragma: no cover (compiled)
        """``gq (4, J, N)``, ``gp (3, J, N)`` from ``c (4, J)``, ``bone (3, J)``, ``rot (N, J, 4)``, ``off (N, J, 3)``
        (the clip's own arrays, float32 or float64: a float32 operand is widened exactly, as numpy's ``astype``
        would, before any arithmetic).

        Per joint and frame: ``λ = c r``, ``τ = c o c⁻¹ + bone`` (see :func:`kinematics._qmul`, ``_qrot``), then
        ``m* = m*_f λ`` and ``p* = p*_f + m*_f τ m*_f⁻¹`` with the parent's values already final (parents
        precede their children). ``gq`` and ``gp`` first hold ``λ`` and ``τ``.
        """
        n_frames = rot.shape[0]
        for i in range(parents.shape[0]):
            aw, ax, ay, az = c[0, i], c[1, i], c[2, i], c[3, i]
            for n in range(n_frames):
                bw, bx, by, bz = (
                    np.float64(rot[n, i, 0]),
                    np.float64(rot[n, i, 1]),
                    np.float64(rot[n, i, 2]),
                    np.float64(rot[n, i, 3]),
                )
                gq[0, i, n] = aw * bw - ax * bx - ay * by - az * bz
                gq[1, i, n] = aw * bx + ax * bw + ay * bz - az * by
                gq[2, i, n] = aw * by - ax * bz + ay * bw + az * bx
                gq[3, i, n] = aw * bz + ax * by - ay * bx + az * bw
            if has_off:
                for n in range(n_frames):
                    vx, vy, vz = np.float64(off[n, i, 0]), np.float64(off[n, i, 1]), np.float64(off[n, i, 2])
                    tx, ty, tz = 2 * (ay * vz - az * vy), 2 * (az * vx - ax * vz), 2 * (ax * vy - ay * vx)
                    gp[0, i, n] = vx + aw * tx + (ay * tz - az * ty) + bone[0, i]
                    gp[1, i, n] = vy + aw * ty + (az * tx - ax * tz) + bone[1, i]
                    gp[2, i, n] = vz + aw * tz + (ax * ty - ay * tx) + bone[2, i]
            else:
                for n in range(n_frames):
                    gp[0, i, n], gp[1, i, n], gp[2, i, n] = bone[0, i], bone[1, i], bone[2, i]
            f = parents[i]
            if f < 0:
                continue
            for n in range(n_frames):
                lw, lx, ly, lz = gq[0, i, n], gq[1, i, n], gq[2, i, n], gq[3, i, n]
                px, py, pz = gp[0, i, n], gp[1, i, n], gp[2, i, n]
                qw, qx, qy, qz = gq[0, f, n], gq[1, f, n], gq[2, f, n], gq[3, f, n]
                gq[0, i, n] = qw * lw - qx * lx - qy * ly - qz * lz
                gq[1, i, n] = qw * lx + qx * lw + qy * lz - qz * ly
                gq[2, i, n] = qw * ly - qx * lz + qy * lw + qz * lx
                gq[3, i, n] = qw * lz + qx * ly - qy * lx + qz * lw
                tx, ty, tz = 2 * (qy * pz - qz * py), 2 * (qz * px - qx * pz), 2 * (qx * py - qy * px)
                gp[0, i, n] = gp[0, f, n] + (px + qw * tx + (qy * tz - qz * ty))
                gp[1, i, n] = gp[1, f, n] + (py + qw * ty + (qz * tx - qx * tz))
                gp[2, i, n] = gp[2, f, n] + (pz + qw * tz + (qx * ty - qy * tx))

    return compose


def kernel():
    """The compiled composition kernel, or None when numba is not installed or ``MOBJAVERSE_NO_JIT`` is set."""
    global _KERNEL
    if os.environ.get("MOBJAVERSE_NO_JIT", "") not in ("", "0"):
        return None
    if _KERNEL is None:
        try:
            _KERNEL = _warm(_build())
        except ImportError:
            log.info("numba is not installed (pip install 'mobjaverse[fast]'): forward kinematics runs in numpy")
            _KERNEL = False
        except Exception as e:  # no writable cache location (a read-only install): compile in memory
            log.info("numba cannot cache the FK kernel (%s): compiling it in memory", e)
            try:
                _KERNEL = _warm(_build(cache=False))
            except Exception:
                log.warning("numba failed to compile the FK kernel: forward kinematics runs in numpy", exc_info=True)
                _KERNEL = False
    return _KERNEL or None


def _warm(k):
    """Compile (or load from the cache) now, on a one-joint pose, so that a failure shows here and not mid-run."""
    for dtype in (np.float32, np.float64):  # the clips' float32 arrays, and float64 ones from other callers
        k(
            np.array([-1], np.int64),
            np.ones((4, 1)),
            np.zeros((3, 1)),
            np.ones((1, 1, 4), dtype),
            np.zeros((1, 1, 3), dtype),
            True,
            np.empty((4, 1, 1)),
            np.empty((3, 1, 1)),
        )
    return k


def _as_input(a) -> np.ndarray:
    a = np.asarray(a)
    return np.ascontiguousarray(a if a.dtype in (np.float32, np.float64) else a.astype(np.float64))


def compose(parents, c, bone, rot, off) -> tuple[np.ndarray, np.ndarray]:
    """Run the kernel on ``rot (N, J, 4)``, ``off (N, J, 3) | None``: ``(gq (4, J, N), gp (3, J, N))`` float64,
    laid out as the numpy path lays them out (component-major, joint-major)."""
    n, j = rot.shape[0], rot.shape[1]
    gq = np.empty((4, j, n), np.float64)
    gp = np.empty((3, j, n), np.float64)
    rc = _as_input(rot)  # read in place: no float64 copy, no transposed copy
    oc = np.zeros((1, 1, 3), rc.dtype) if off is None else _as_input(off)  # None: τ = bone
    kernel()(
        np.ascontiguousarray(parents, dtype=np.int64),
        np.ascontiguousarray(c),
        np.ascontiguousarray(bone),
        rc,
        oc,
        off is not None,
        gq,
        gp,
    )
    return gq, gp

"""FBX curve rules used by the Blender path (``fbx_curves.py``, numpy only: runs without Blender)."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse.readers.blender import fbx_curves as fc

S = fc.KTIME_PER_S


def _attrs(n, flags, data=(0.0, 0.0, 0.0, 0.0)):
    return fc.key_attributes(n, [flags], list(data), [n])


def test_cubic_with_stored_slopes_is_the_hermite_spline():
    times = np.array([0.0, 1.0]) * S
    values = np.array([0.0, 1.0])
    flags, data = _attrs(2, fc.INTERP_CUBIC | fc.TANGENT_USER, (2.0, -1.0, 0.0, 0.0))
    t = np.linspace(0, 1, 11)
    got = fc.evaluate(times, values, flags, data, t * S)
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    assert got == pytest.approx(h01 * 1.0 + h10 * 2.0 + h11 * -1.0 + h00 * 0.0, abs=1e-12)


def test_weights_of_a_third_change_nothing_and_other_weights_bend_time():
    times, values = np.array([0.0, 2.0]) * S, np.array([1.0, 3.0])
    packed = np.array([(3333 << 16) | 3333], dtype=np.int32).view(np.float32)[0]
    plain = _attrs(2, fc.INTERP_CUBIC | fc.TANGENT_USER, (0.5, 0.5, 0.0, 0.0))
    third = _attrs(
        2, fc.INTERP_CUBIC | fc.TANGENT_USER | fc.WEIGHTED_RIGHT | fc.WEIGHTED_NEXT_LEFT, (0.5, 0.5, packed, 0.0)
    )
    t = np.linspace(0, 2, 9) * S
    assert fc.evaluate(times, values, *third, t) == pytest.approx(fc.evaluate(times, values, *plain, t), abs=1e-3)
    heavy = np.array([(8000 << 16) | 8000], dtype=np.int32).view(np.float32)[0]
    bent = _attrs(
        2, fc.INTERP_CUBIC | fc.TANGENT_USER | fc.WEIGHTED_RIGHT | fc.WEIGHTED_NEXT_LEFT, (0.5, 0.5, heavy, 0.0)
    )
    assert np.abs(fc.evaluate(times, values, *bent, t) - fc.evaluate(times, values, *plain, t)).max() > 1e-2


def test_constant_linear_and_auto_keys():
    times, values = np.array([0.0, 1.0, 2.0, 3.0]) * S, np.array([0.0, 2.0, 2.0, 5.0])
    t = np.array([0.5, 1.5, 2.5]) * S
    assert fc.evaluate(times, values, *_attrs(4, fc.INTERP_CONSTANT), t) == pytest.approx([0.0, 2.0, 2.0])
    nxt = _attrs(4, fc.INTERP_CONSTANT | fc.CONSTANT_NEXT)
    assert fc.evaluate(times, values, *nxt, t) == pytest.approx([2.0, 2.0, 5.0])
    assert fc.evaluate(times, values, *_attrs(4, fc.INTERP_LINEAR), t) == pytest.approx([1.0, 2.0, 3.5])
    # auto keys: cardinal slopes, flat at the ends; a clamped key equal to its neighbour is flat
    slope, _ = fc._auto_slopes(times, values, np.full(4, fc.INTERP_CUBIC | fc.TANGENT_AUTO))
    assert slope == pytest.approx([0.0, 1.0, 1.5, 0.0])
    clamped, _ = fc._auto_slopes(times, values, np.full(4, fc.INTERP_CUBIC | fc.TANGENT_AUTO | fc.CLAMP))
    assert clamped == pytest.approx([0.0, 0.0, 0.0, 0.0])
    # outside the keys the curve holds its end values
    assert fc.evaluate(times, values, *_attrs(4, fc.INTERP_LINEAR), np.array([-1.0, 4.0]) * S).tolist() == [0.0, 5.0]


def test_sample_times_add_the_output_grid_and_keep_the_keys():
    times = np.array([1 / 24, 5 / 24, 9 / 24]) * S
    got = fc.sample_times(times, 30.0) / S
    assert set(np.round(times / S, 9)) <= set(np.round(got, 9))
    for k in range(2, 12):  # 30 fps from time 0 and from the first key, inside the curve's range
        assert np.min(np.abs(got - k / 30)) < 1e-9
        assert np.min(np.abs(got - (1 / 24 + (k - 2) / 30))) < 1e-9 or 1 / 24 + (k - 2) / 30 > 9 / 24
    assert np.all(np.diff(got) > 0)


def test_sample_times_follow_the_take_start():
    """A curve that starts after its take gets the take's grid (the Blender path samples from the take start)."""
    take_start, fps = 1 / 24, 30.0
    times = np.array([5 / 24, 9 / 24, 13 / 24]) * S
    got = fc.sample_times(times, fps, [take_start * S]) / S
    grid = take_start + np.arange(20) / fps
    inside = grid[(grid >= 5 / 24) & (grid <= 13 / 24)]
    assert all(np.min(np.abs(got - g)) < 1e-9 for g in inside)
    assert got.min() == pytest.approx(5 / 24) and got.max() == pytest.approx(13 / 24)

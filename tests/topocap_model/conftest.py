"""Shared fixtures of the TopoCap tests."""

import pytest

from .helpers import batch_from_clips, make_clips


@pytest.fixture
def batch():
    """Three generated clips of 5, 9 and 7 joints, 10 frames, the first one 7 frames long (padded frames)."""
    b = batch_from_clips(make_clips(3, joints=(5, 9, 7), frames=10))
    b["frame_mask"][0, 7:] = False
    return b

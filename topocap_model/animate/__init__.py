"""``topocap animate``: a video (or a folder of frames) plus any rigged character -> its animation as glTF."""

from .pipeline import animate, load_rig, predict_motion, read_frames

__all__ = ["animate", "load_rig", "predict_motion", "read_frames"]

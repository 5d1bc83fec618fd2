"""The visual-encoder factory: encoder name -> builder, and :func:`build_encoder`.

The production encoders are ``builtin``, ``keypoints`` and ``dinov2``. A builder is called with keywords
``grid, width, path, keypoints, depth, skeleton_dim, joint_depth, joint_relations, joint_noise`` and returns a
:class:`~.base.VisualEncoder`; :func:`register_encoder` adds one, e.g. the true-joints diagnostic
(``experiments/diagnostics.py`` registers ``joints``), which reads a clip's true joints and so cannot read a
user's video: it stays out of this table.
"""

from __future__ import annotations

from collections.abc import Callable

from .base import VisualEncoder

Builder = Callable[..., VisualEncoder]


def refuse_builtin_options(kind: str, keypoints: int, depth: int) -> None:
    """The built-in encoder's soft keypoints and depth asked of another encoder: a ValueError."""
    if keypoints:
        raise ValueError(f"keypoints ({keypoints}) are a feature of the builtin encoder, not of {kind!r}")
    if depth != 1:
        raise ValueError(f"depth ({depth}) is a feature of the builtin encoder, not of {kind!r}")


def _builtin(grid, width, keypoints, depth, **_) -> VisualEncoder:
    from .builtin import BuiltinEncoder

    return BuiltinEncoder(width, grid, keypoints, depth)


def _keypoints(grid, width, keypoints, depth, skeleton_dim, **_) -> VisualEncoder:
    if keypoints:
        raise ValueError(
            f"keypoints ({keypoints}): the 'keypoints' encoder finds every joint of the rig, "
            "it takes no count of soft keypoints"
        )
    if skeleton_dim is None:
        raise ValueError("encoder 'keypoints' needs skeleton_dim, the width of the CVAE's structural tokens")
    from .keypoints import KeypointEncoder

    return KeypointEncoder(width, grid, skeleton_dim, depth)


def _dinov2(grid, path, keypoints, depth, **_) -> VisualEncoder:
    refuse_builtin_options("dinov2", keypoints, depth)
    if not path:
        raise ValueError("encoder 'dinov2' needs encoder_path: a local folder with config.json and weights")
    from .dinov2 import Dinov2Encoder

    return Dinov2Encoder(path, grid)


#: name -> builder of every encoder :func:`build_encoder` knows
ENCODERS: dict[str, Builder] = {"builtin": _builtin, "keypoints": _keypoints, "dinov2": _dinov2}
#: the encoders that take the true-joints options (``joint_depth``, ``joint_noise``)
JOINT_OPTIONS: set[str] = set()


def register_encoder(name: str, builder: Builder, joint_options: bool = False) -> None:
    """Add encoder ``name`` (``joint_options``: it takes ``joint_depth`` and ``joint_noise``)."""
    ENCODERS[name] = builder
    if joint_options:
        JOINT_OPTIONS.add(name)


def build_encoder(
    kind: str,
    grid: int,
    width: int = 64,
    path: str | None = None,
    keypoints: int = 0,
    depth: int = 1,
    joint_depth: bool = False,
    skeleton_dim: int | None = None,
    joint_relations: bool = True,
    joint_noise: float = 0.0,
) -> VisualEncoder:
    """The encoder ``kind`` (``builtin``, ``keypoints``, ``dinov2``, or one added by :func:`register_encoder`;
    ``dinov2`` needs the local checkpoint folder ``path``); ``keypoints`` and ``depth``: the built-in encoder's
    soft keypoints and convolutions per stage (:class:`~.builtin.BuiltinEncoder`; ``depth`` also the backbone's of
    the ``keypoints`` encoder, :class:`~.keypoints.KeypointEncoder`, which finds every joint of the rig);
    ``skeleton_dim``: the width of the structural tokens that say which joint is which (the ``keypoints``
    encoder); ``joint_depth``, ``joint_relations`` and ``joint_noise``: options of the true-joints diagnostic."""
    for name, value in (("joint_depth", joint_depth), ("joint_noise", joint_noise)):
        if value and kind not in JOINT_OPTIONS:
            raise ValueError(f"{name} is a feature of the 'joints' diagnostic, not of {kind!r}")
    if kind not in ENCODERS:
        hint = " ('joints', the true-joints diagnostic, is registered by experiments/diagnostics.py)"
        raise ValueError(f"unknown visual encoder {kind!r}; choose from {sorted(ENCODERS)}{hint}")
    return ENCODERS[kind](
        grid=grid,
        width=width,
        path=path,
        keypoints=keypoints,
        depth=depth,
        skeleton_dim=skeleton_dim,
        joint_depth=joint_depth,
        joint_relations=joint_relations,
        joint_noise=joint_noise,
    )

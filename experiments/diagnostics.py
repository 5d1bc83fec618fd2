"""The true-joints diagnostic as a visual encoder: importing this module registers ``model.encoder=joints``.

``joints`` (:class:`topocap_model.visual.joints.JointEvidenceEncoder`) reads the clip's true joints through the
video's recorded camera instead of its pixels, to tell whether a shortfall of the flow model is the pixels' or
the rest of the model's. It cannot read a user's video, so the production factory
(:mod:`topocap_model.visual.factory`) does not offer it; the experiments that use it import this module.
"""

from __future__ import annotations

from topocap_model.visual.factory import refuse_builtin_options, register_encoder


def _joints(grid, width, keypoints, depth, skeleton_dim, joint_depth, joint_relations, joint_noise, **_):
    refuse_builtin_options("joints", keypoints, depth)
    if skeleton_dim is None:
        raise ValueError("encoder 'joints' needs skeleton_dim, the width of the CVAE's structural tokens")
    from topocap_model.visual.joints import JointEvidenceEncoder

    return JointEvidenceEncoder(width, grid, skeleton_dim, joint_depth, relations=joint_relations, noise=joint_noise)


register_encoder("joints", _joints, joint_options=True)

"""The loop-free structural descriptors equal a per-level reference on random trees, padding included."""

import torch

from topocap_model.kinematics import joint_depths
from topocap_model.structure import ancestor_matrix, structural_features


def _reference(parents, joint_mask):
    """The original bottom-up loop over depth levels (children push size and height into their parents)."""
    depth = joint_depths(parents)
    is_child = (parents >= 0) & joint_mask
    par = parents.clamp_min(0)
    degree = torch.zeros_like(parents).scatter_add_(1, par, is_child.long())
    size, height = torch.ones_like(parents), torch.zeros_like(parents)
    for d in range(int(depth.max()), 0, -1):
        at = (depth == d) & is_child
        size = size.scatter_add(1, par, torch.where(at, size, 0))
        height = height.scatter_reduce(1, par, torch.where(at, height + 1, 0), reduce="amax")
    return {"depth": depth, "degree": degree, "size": size, "height": height, "leaf": (degree == 0).long()}


def _random_trees(b, j, seed):
    g = torch.Generator().manual_seed(seed)
    parents = -torch.ones(b, j, dtype=torch.long)
    mask = torch.zeros(b, j, dtype=torch.bool)
    for i in range(b):
        n = int(torch.randint(1, j + 1, (1,), generator=g))
        mask[i, :n] = True
        for k in range(1, n):  # a parent among the previous joints; chains now and then for depth
            parents[i, k] = k - 1 if torch.rand((), generator=g) < 0.5 else int(torch.randint(0, k, (1,), generator=g))
    return parents, mask


def test_structural_features_equal_the_level_loop():
    for seed, (b, j) in enumerate([(6, 9), (4, 33), (3, 64), (2, 1), (2, 2)]):
        parents, mask = _random_trees(b, j, seed)
        ref = _reference(parents, mask)
        for depth in (None, joint_depths(parents)):
            got = structural_features(parents, mask, depth)
            for k, v in ref.items():
                assert torch.equal(got[k], v), (seed, k)


def test_ancestor_matrix_of_a_deep_chain():
    j = 40
    parents = torch.arange(-1, j - 1)[None]  # a chain: depth 39
    anc = ancestor_matrix(parents)[0]
    assert torch.equal(anc, torch.tril(torch.ones(j, j)))

"""A sampler that gives every skeletal topology the same share of the samples.

The public Mobjaverse release is about three quarters bipeds; sampling clips uniformly would train
mostly on one tree. Each clip is drawn with probability proportional to one over the number of clips
that share its ``topology_hash``, so every topology is equally likely and clips within a topology are
equally likely.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Sequence

import torch
from torch.utils.data import Sampler


class TopologyBalancedSampler(Sampler[int]):
    """Draw dataset indices so that every ``topology_hash`` is sampled equally often.

    Args:
        dataset: any dataset with a ``topology_hashes`` sequence (one per item), such as
            :class:`mobjaverse.torch_data.ClipWindowDataset`; or that sequence itself.
        num_samples: indices per epoch (default: the dataset's length).
        replacement: draw with replacement (the default; without it, ``num_samples`` is capped at the length
            and a topology with few clips runs out).
        seed: seed; epoch ``e`` uses ``(seed, e)``. The epoch advances after each pass unless set with
            :meth:`set_epoch`.
    """

    def __init__(self, dataset, num_samples: int | None = None, replacement: bool = True, seed: int = 0):
        hashes: Sequence[str] = getattr(dataset, "topology_hashes", dataset)
        if isinstance(hashes, str) or not hasattr(hashes, "__len__"):
            raise TypeError("TopologyBalancedSampler needs a dataset with a topology_hashes sequence")
        self.topology_hashes = list(hashes)
        n = len(self.topology_hashes)
        if n == 0:
            raise ValueError("cannot sample from an empty dataset")
        counts = Counter(self.topology_hashes)
        self.num_topologies = len(counts)
        self.weights = torch.tensor([1.0 / counts[h] for h in self.topology_hashes], dtype=torch.float64)
        self.replacement = replacement
        self.num_samples = n if num_samples is None else int(num_samples)
        if self.num_samples <= 0:
            raise ValueError(f"num_samples must be positive, got {self.num_samples}")
        if not replacement and self.num_samples > n:
            raise ValueError(f"num_samples {self.num_samples} > {n} items without replacement")
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[int]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        self.epoch += 1
        idx = torch.multinomial(self.weights, self.num_samples, self.replacement, generator=g)
        yield from idx.tolist()

"""The resumable sampler by hand: a shuffled, seeded, drop-last DistributedSampler whose order can
skip what a mid-epoch resume has already seen (the resume test compares two runs of the same
sampler, so it cannot see a change that both runs share)."""

from __future__ import annotations

import torch
from torch.utils.data.distributed import DistributedSampler

from pyfu_registry.train.data_feed import ResumableSampler

DATA = list(range(11))


def test_order_is_the_seeded_shuffled_drop_last_distributed_order() -> None:
    for rank in (0, 1):
        sampler = ResumableSampler(DATA, num_replicas=2, rank=rank, seed=7)
        reference = DistributedSampler(DATA, num_replicas=2, rank=rank, shuffle=True, seed=7, drop_last=True)
        for epoch in (0, 3):
            sampler.set_epoch(epoch)
            reference.set_epoch(epoch)
            assert list(sampler) == list(reference)
        assert sampler.skip == 0 and len(sampler) == 5  # 11 samples, 2 ranks, the odd one dropped


def test_the_order_is_shuffled_and_depends_on_the_seed() -> None:
    first = list(ResumableSampler(DATA, num_replicas=1, rank=0, seed=0))
    assert sorted(first) == DATA and first != DATA
    assert list(ResumableSampler(DATA, num_replicas=1, rank=0, seed=1)) != first
    generator = torch.Generator().manual_seed(0)  # DistributedSampler's rule: randperm seeded by seed + epoch
    assert first == torch.randperm(len(DATA), generator=generator).tolist()


def test_skip_drops_the_first_samples_and_shortens_the_length() -> None:
    sampler = ResumableSampler(DATA, num_replicas=2, rank=1, seed=3)
    full = list(sampler)
    sampler.skip = 2
    assert list(sampler) == full[2:] and len(sampler) == 3
    sampler.skip = 9
    assert list(sampler) == [] and len(sampler) == 0

"""What feeds a training stage: the data source, the resumable per-rank sampler, batches on the device."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import torch
from torch.utils.data import Dataset, DistributedSampler

from .config import StageConfig

DatasetFactory = Callable[..., Dataset]
Collate = Callable[[list], dict]


@dataclass
class DataSource:
    """How the engine gets data: ``build_dataset(data_config, split, purpose, augment)`` and ``collate``."""

    build_dataset: DatasetFactory
    collate: Collate

    @classmethod
    def default(cls) -> DataSource:
        from ..data.datasets import build_dataset, collate

        return cls(build_dataset, collate)


class ResumableSampler(DistributedSampler):
    """DistributedSampler (shuffled per epoch via ``set_epoch``) that can skip the first
    ``skip`` samples of this rank's order — resuming mid-epoch."""

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed, drop_last=True)
        self.skip = 0

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())
        return iter(indices[self.skip:])

    def __len__(self) -> int:
        return max(0, self.num_samples - self.skip)


def to_device(batch: dict, device: torch.device) -> dict:
    """Move the tensors of a batch to ``device`` (``meta`` and other values stay)."""
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def augment_options(config: StageConfig) -> dict[str, Any]:
    """The stage's training augmentations as the data set expects them."""
    return {"flip": config.flip, "crop": config.crop, "blur": config.blur, "rotation_deg": config.rotation_deg}

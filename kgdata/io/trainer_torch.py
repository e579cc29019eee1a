"""The torch datasets of the shards (imports torch; ``pip install kgdata[torch]``): a
:class:`~kgdata.io.shards.ShardReader`'s sample dicts (:class:`ShardDataset`) and its samples in a
trainer's format (:class:`TrainerDataset`, :mod:`kgdata.io.trainer`). Both are picklable, for
spawned ``DataLoader`` workers. :class:`SourceWeightedSampler` draws the samples of a shard
folder of several sources in proportion to their weights."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from kgdata.io.trainer import TrainerSamples


def _tensor(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


class ShardDataset(Dataset):
    """A :class:`~kgdata.io.shards.ShardReader` as a map-style torch dataset: tensors for the
    arrays, strings left as they are."""

    def __init__(self, reader):
        self.reader = reader

    def __len__(self) -> int:
        return len(self.reader)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return {k: torch.as_tensor(v) if isinstance(v, np.ndarray | np.number) else v
                for k, v in self.reader[i].items()}


class TrainerDataset(Dataset):
    """A map-style torch dataset of :class:`TrainerSamples`: tensors of the format's dtypes
    (``cat_id`` a Python int, so that ``default_collate`` stacks it as int64)."""

    def __init__(self, samples: TrainerSamples):
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> tuple:
        return tuple(_tensor(v) for v in self.samples[i])


class SourceWeightedSampler(Sampler):
    """``n`` indices of a :class:`~kgdata.io.shards.ShardReader` per epoch, its sources in
    proportion to their weights (:meth:`~kgdata.io.shards.ShardReader.weighted_indices`);
    epoch ``e`` (:meth:`set_epoch`, 0 at first) draws with seed ``seed + e``."""

    def __init__(self, reader, n: int, seed: int = 0):
        self.reader, self.n, self.seed, self.epoch = reader, n, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        return iter(self.reader.weighted_indices(self.n, self.seed + self.epoch).tolist())

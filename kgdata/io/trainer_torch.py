"""The torch side of :mod:`kgdata.io.trainer` (imports torch; ``pip install kgdata[torch]``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from kgdata.io.trainer import TrainerSamples


def _tensor(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


class TrainerDataset(Dataset):
    """A map-style torch dataset of :class:`TrainerSamples`: tensors of the format's dtypes
    (``cat_id`` a Python int, so that ``default_collate`` stacks it as int64)."""

    def __init__(self, samples: TrainerSamples):
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> tuple:
        return tuple(_tensor(v) for v in self.samples[i])

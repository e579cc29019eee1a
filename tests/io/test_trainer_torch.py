"""``kgdata.io.trainer_torch``: the torch datasets, their batches through DataLoader workers."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.io.shards import ShardReader
from tests.trainer_fixtures import SPD_NAMES, assert_same, references


def test_torch_dataset_adapter(sharded):
    torch = pytest.importorskip("torch")
    out, _ = sharded
    dataset = ShardReader(out, split=None).torch()
    item = dataset[0]
    assert len(dataset) == len(ShardReader(out, split=None))
    assert isinstance(item["points"], torch.Tensor) and isinstance(item["key"], str)


def test_torch_spd_batches_through_two_workers_equal_spd_construction(data):
    torch = pytest.importorskip("torch")
    from torch.utils.data import DataLoader

    dataset = ShardReader(data["shards"], split=None).torch(format="spd")
    loader = DataLoader(dataset, batch_size=4, num_workers=2, shuffle=False)
    expected = references(data)
    batches = list(loader)
    assert sum(len(b[0]) for b in batches) == len(expected)
    dtypes = (torch.float32, torch.float32, torch.int64, torch.int64, torch.float32,
              torch.float32, torch.float32, torch.float32)
    for column, (name, dtype) in enumerate(zip(SPD_NAMES, dtypes, strict=True)):
        ours = torch.cat([b[column] for b in batches])
        assert ours.dtype == dtype, name
        theirs = np.stack([e[column] for e in expected])
        assert_same(ours.numpy(), theirs, name)

"""Trainer-ready samples (``ShardReader.samples``) against an independent re-implementation of
SPD's ``PoseDataset.__getitem__`` (evaluation mode) run on the frame files themselves, and the
KGNet format's additions."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.io.shards import ShardReader
from tests.trainer_fixtures import GRASP_FRAME, SPD_NAMES, assert_same, references


def test_spd_samples_equal_spd_construction(data):
    reader = ShardReader(data["shards"], split=None)
    samples = reader.samples("spd")
    expected = references(data)
    assert len(samples) == len(expected) >= 10
    categories = set()
    for i, reference in enumerate(expected):
        ours = samples[i]
        assert len(ours) == 8
        for name, a, b in zip(SPD_NAMES, ours, reference[:8], strict=True):
            assert_same(a, b, name)
        categories.add(int(ours[3]))
    assert {0, 5} <= categories or {1, 5} <= categories or {3, 5} <= categories  # sym + mug


def test_kgnet_adds_dpm_graspness_and_the_frames_graspable_label(data):
    reader = ShardReader(data["shards"], split=None)
    samples = reader.samples("kgnet")
    frame_label = np.load(data["grasps"] / GRASP_FRAME[0] /
                          f"{GRASP_FRAME[1]:04d}_graspness.npz")["graspable_map"]
    labelled = 0
    for i, reference in enumerate(references(data)):
        ours = samples[i]
        assert len(ours) == 11
        assert_same(ours[8], reference[8], "dpm")
        assert ours[8].shape == (2, 48, 3)
        graspness, pixels = reference[9], reference[10]
        np.testing.assert_array_equal(ours[9], graspness)
        assert ours[10].dtype == np.bool_
        key = reader[i]["key"].split("/")
        if (key[0], int(key[1])) == GRASP_FRAME:
            np.testing.assert_array_equal(ours[10], frame_label[pixels[:, 0], pixels[:, 1]])
            labelled += 1
        else:
            assert not ours[10].any()
    assert labelled >= 1


def test_bad_format_and_missing_fields(data):
    with pytest.raises(ValueError, match="format"):
        ShardReader(data["shards"], split=None).samples("nocs")
    with pytest.raises(ValueError, match="needs"):
        ShardReader(data["shards"], split=None, fields=["rgb"]).samples("spd")

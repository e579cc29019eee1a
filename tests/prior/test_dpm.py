"""``kgdata.prior.dpm``: batched statistics equal one pass; the DPM is calibrated on held-out
procedural instances."""

from __future__ import annotations

import numpy as np

from kgdata.prior.category import load_instances
from kgdata.prior.dpm import DeltaStatistics, instance_deltas
from kgdata.prior.kgm import KnowledgeGuidedModel
from kgdata.prior.stage import category_folders
from tests.prior_fixtures import NP, normalized, write_meshes


def test_welford_batches_equal_one_pass():
    deltas = np.random.default_rng(1).normal(size=(9, 16, 3))
    stats = DeltaStatistics.empty(16).add(deltas[:4]).add(deltas[4:5]).add(deltas[5:])
    np.testing.assert_allclose(stats.mean, deltas.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(stats.std, deltas.std(axis=0, ddof=1), atol=1e-12)


def test_dpm_is_calibrated_on_held_out_procedural_instances(tmp_path):
    """With enough instances (20) the DPM covers >= 90% of held-out delta coordinates."""
    src = tmp_path / "raw"
    write_meshes(src, "mug", 24, seed=7)
    clouds, _ = load_instances("mug", category_folders(normalized(tmp_path / "m", src))["mug"],
                               NP)
    train, held = clouds[:20], clouds[20:]
    model = KnowledgeGuidedModel(points=NP, kmeans_iterations=15).fit(
        train, False, np.random.default_rng(0)).model_.astype(np.float64)
    stats = DeltaStatistics.empty(NP).add(instance_deltas(model, train))
    rate = np.mean(np.abs(instance_deltas(model, held) - stats.mean) <= 2 * stats.std)
    print(f"procedural mugs: {rate:.3f} of held-out delta coordinates within mean +- 2 std")
    assert rate >= 0.9

"""The prior stage on the real meshes of the third-party data set, normalised by the project.

Prints, per category, the leave-one-out Chamfer distances of the KGM, the mean-shape baseline
and the SPD prior, the deformation ratios and the calibration of the DPM on held-out instances.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from kgdata.batch.executors import LocalExecutor
from kgdata.categories import SPD_ORDER, is_symmetric
from kgdata.config import NormalizeConfig, PriorConfig
from kgdata.geometry import bbox_center_extents, chamfer_distance, nocs_normalize_points
from kgdata.io.priors import read_category
from kgdata.mesh.sample import farthest_point_indices
from kgdata.normalize.stage import run_normalize
from kgdata.prior.category import load_instances
from kgdata.prior.dpm import DeltaStatistics, instance_deltas
from kgdata.prior.kgm import KnowledgeGuidedModel
from kgdata.prior.stage import category_folders, run_prior
from kgdata.seeding import unit_rng

pytestmark = pytest.mark.real

SPD_PRIOR = "shape_priors/spd_object_deformnet/mean_points_emb.npy"
#: Held-out instances per category for the calibration check (spread over the category).
HELD_OUT = 4


@pytest.fixture(scope="module")
def built(test_data, tmp_path_factory):
    models = tmp_path_factory.mktemp("models")
    run_normalize(NormalizeConfig(), test_data / "meshes", models, LocalExecutor(2))
    out = tmp_path_factory.mktemp("priors")
    config = PriorConfig(reference=str(test_data / SPD_PRIOR))
    report = run_prior(config, models, out, LocalExecutor(2))
    assert not report["failed"], report["failed"]
    clouds = {c: load_instances(c, f, config.points)[0]
              for c, f in category_folders(models).items() if c in SPD_ORDER}
    return models, out, config, clouds


@pytest.fixture(scope="module")
def leave_one_out(built, test_data):
    """Per category with >= 3 instances: LOO Chamfers (KGM, baseline, SPD) and held-out rates."""
    _, _, config, clouds = built
    spd = np.load(test_data / SPD_PRIOR)
    results = {}
    for category, instances in clouds.items():
        n = len(instances)
        if n < 3:
            continue
        spd_row = nocs_normalize_points(spd[SPD_ORDER.index(category)])
        held = set(np.linspace(0, n - 1, min(HELD_OUT, n)).round().astype(int).tolist())
        chamfers, within, counts = [], [], []
        for i in range(n):
            rest = instances[:i] + instances[i + 1:]
            estimator = KnowledgeGuidedModel(**config.estimator_params()).fit(
                rest, is_symmetric(category), unit_rng(config.seed, "prior", category))
            chamfers.append([chamfer_distance(p, instances[i]) for p in
                             (estimator.model_, estimator.baseline_, spd_row)])
            if i in held:
                model = estimator.model_.astype(np.float64)
                dpm = DeltaStatistics.empty(len(model)).add(instance_deltas(model, rest))
                delta = instance_deltas(model, [instances[i]])[0]
                within.append(np.mean(np.abs(delta - dpm.mean) <= 2 * dpm.std))
                counts.append(dpm.count)
        results[category] = {"chamfer": np.array(chamfers), "within": np.array(within),
                             "dpm_count": counts}
    print("\nleave-one-out Chamfer (symmetric | instance->prior), NOCS units")
    print(f"{'category':8s} {'n':>3s} {'KGM':>15s} {'baseline':>15s} {'SPD':>15s}")
    for category, r in results.items():
        c = r["chamfer"]
        cells = [f"{c[:, k].mean():.4f} | {c[:, k, 1].mean():.4f}" for k in range(3)]
        print(f"{category:8s} {len(c):3d} " + " ".join(f"{x:>15s}" for x in cells))
    return results


def test_loo_kgm_beats_baseline_on_mug_and_spd_overall(leave_one_out):
    mug = leave_one_out["mug"]["chamfer"]
    assert mug[:, 0, 1].mean() <= mug[:, 1, 1].mean(), "KGM covers the handle"
    every = np.concatenate([r["chamfer"] for r in leave_one_out.values()])
    kgm, spd = every[:, 0].mean(), every[:, 2].mean()
    print(f"mean over {len(every)} held-out instances: KGM {kgm:.4f}, baseline "
          f"{every[:, 1].mean():.4f}, SPD {spd:.4f}")
    assert kgm < spd


def test_deformation_reaches_the_instance(built):
    """Chamfer(model + delta_i, instance_i) <= 20% of Chamfer(model, instance_i) per category,
    with instance_i at the model's resolution (its Np evenly spread points, as the deltas are
    defined). Against all of the instance's points the ratio has a floor set by Np alone (the
    gaps between 1024 points on the surface), so there it is only bounded loosely."""
    models, out, config, clouds = built
    print("\ndeformation Chamfer(model + delta, instance) / Chamfer(model, instance)")
    for category, instances in clouds.items():
        prior = read_category(out / category)
        model = prior.model.astype(np.float64)
        at_np, full = [], []
        for cloud, delta in zip(instances, prior.deltas, strict=True):
            target = np.asarray(cloud, np.float64)[farthest_point_indices(cloud, len(model))]
            at_np.append(np.mean(chamfer_distance(model + delta, target))
                         / np.mean(chamfer_distance(model, target)))
            full.append(np.mean(chamfer_distance(model + delta, cloud))
                        / np.mean(chamfer_distance(model, cloud)))
        print(f"{category:8s} at Np points {np.mean(at_np):.3f}   at all "
              f"{len(instances[0])} points {np.mean(full):.3f}")
        assert np.mean(at_np) <= 0.2, category
        assert np.mean(full) <= 0.4, category


def test_dpm_is_calibrated_on_held_out_instances(leave_one_out):
    """Each category covers what a calibrated DPM of its size can: with m instances a new draw
    falls within mean +- 2 sample std with the Student-t probability (0.83 for m = 4), so the
    90% criterion itself is checked on a larger procedural category in tests/test_prior.py."""
    print("\nheld-out delta coordinates within DPM mean +- 2 std")
    for category, r in leave_one_out.items():
        m = int(np.mean(r["dpm_count"]))
        # What a perfectly calibrated Gaussian DPM of m instances covers (Student t).
        expected = 2 * stats.t.cdf(2 / np.sqrt(1 + 1 / m), m - 1) - 1
        rate = float(r["within"].mean())
        print(f"{category:8s} {rate:.3f}  ({len(r['within'])} held out, DPM of {m}; "
              f"Gaussian expectation {expected:.3f})")
        assert rate >= expected - 0.06, category


def test_mean_points_emb_has_the_spd_layout(built, test_data):
    _, out, config, clouds = built
    stack = np.load(out / "mean_points_emb.npy")
    assert stack.shape == (len(SPD_ORDER), config.points, 3)
    assert stack.dtype == np.float32
    spd = np.load(test_data / SPD_PRIOR)
    assert stack.shape[1:] == spd.shape[1:]
    for row, category in enumerate(SPD_ORDER):
        np.testing.assert_array_equal(stack[row], read_category(out / category).model)
        center, extents = bbox_center_extents(stack[row])
        assert np.abs(center).max() < 1e-3 and abs(np.linalg.norm(extents) - 1) < 1e-3

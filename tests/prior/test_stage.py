"""The prior stage on procedural instances: formats, update == rebuild, determinism, errors,
SPD's mug frame, and updates that name NaN and malformed models."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.categories import SPD_ORDER
from kgdata.config import PriorConfig
from kgdata.io.priors import read_category, read_priors_h5, write_category
from kgdata.prior.category import load_instances
from kgdata.prior.dpm import DeltaStatistics, instance_deltas
from kgdata.prior.stage import category_folders, run_prior, run_prior_update, write_aggregates
from tests.prior_fixtures import MUG_DIAGONAL, NP, mug_points, synthetic_prior
from tests.run_fixtures import copy_tree

# --- SPD's mug frame ------------------------------------------------------------------------

def test_mug_prior_in_spd_frame_maps_back_and_is_body_centred(tmp_path):
    nocs_mug = mug_points()
    priors = tmp_path / "priors"
    write_category(priors / "mug", synthetic_prior("mug", nocs_mug[:1024]))
    write_aggregates(priors, PriorConfig(points=1024))
    spd = np.load(priors / "spd" / "mean_points_emb.npy")[5].astype(np.float64)
    meta = json.loads((priors / "spd" / "mug_meta.json").read_text())
    kgdata_nocs = np.load(priors / "mean_points_emb.npy")[5].astype(np.float64)
    np.testing.assert_allclose(spd / meta["scale"] - np.array(meta["shift"]), kgdata_nocs,
                               atol=1e-6)
    # geometry: the body axis (x = 0 before normalisation, -0.1 / D after) goes to x = 0, so
    # the shift is 0.1 / D; the body then spans x -0.3 / D.., and the origin-centred box
    # 2 * (0.5, 0.35, 0.3) / D is scaled to diagonal 1
    assert abs(meta["shift"][0] - 0.1 / MUG_DIAGONAL) < 0.005
    half = 2 * np.linalg.norm([0.5, 0.35, 0.3])
    assert abs(spd[:, 0].min() + 0.3 / half) < 0.005 and abs(spd[:, 0].max() - 0.5 / half) < 0.005
    assert np.isclose(np.linalg.norm(2 * np.abs(spd).max(0)), 1.0, atol=1e-6)


def test_prior_update_names_nan_and_malformed_models(project, reference, tmp_path):
    from kgdata.prior.stage import run_prior_update

    out = copy_tree(project, tmp_path, ("models", "priors"))
    for name, damage in (("mug_nan", "nan"), ("mug_bad", "meta")):
        shutil.copytree(out / "models" / "mug" / "mug_000", out / "models" / "mug" / name)
        if damage == "nan":
            points = np.load(out / "models" / "mug" / name / "points.npy")
            points[3, 1] = np.nan
            np.save(out / "models" / "mug" / name / "points.npy", points)
        else:
            meta = json.loads((out / "models" / "mug" / name / "meta.json").read_text())
            meta["metric_diagonal"] = "large"
            (out / "models" / "mug" / name / "meta.json").write_text(json.dumps(meta))
    report = run_prior_update(out / "models", out / "priors", LocalExecutor(1))
    assert report["counts"]["failed"] == 1
    failure = report["failed"][0]
    assert failure["key"] == "mug" and "mug_" in failure["path"]
    assert "NaN" in failure["reason"] or "malformed" in failure["reason"]
    shutil.rmtree(out / "models" / "mug" / "mug_bad")
    np.save(out / "priors" / "mug" / "model.npy",
            np.full_like(np.load(out / "priors" / "mug" / "model.npy"), np.nan))
    report = run_prior_update(out / "models", out / "priors", LocalExecutor(1))
    assert any(f["path"].endswith("mug/model.npy") and "NaN" in f["reason"]
               for f in report["failed"]), report["failed"]


CONFIG = PriorConfig(points=NP, kmeans_iterations=15)


def digests(root: Path) -> dict[str, str]:
    """Every output except the reports (they carry timings)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "report.json"}


def test_build_writes_every_format(models, tmp_path):
    out = tmp_path / "priors"
    report = run_prior(CONFIG, models, out, LocalExecutor(1))
    assert report["counts"] == {"done": 2, "skipped": 0, "failed": 0}
    for category, n in (("mug", 6), ("can", 4)):
        prior = read_category(out / category)
        assert prior.model.shape == (NP, 3) and prior.model.dtype == np.float32
        assert prior.dpm.shape == (2, NP, 3) and prior.dpm.dtype == np.float32
        assert prior.deltas.shape == (n, NP, 3) and len(prior.instances) == n
        assert (prior.dpm[1] >= 0).all()
        assert (out / category / "prior.png").stat().st_size > 1000
        summary = json.loads((out / category / "report.json").read_text())["summary"]
        assert {"kgm", "baseline", "deformation_ratio"} <= set(summary)
    stack = np.load(out / "mean_points_emb.npy")
    assert stack.shape == (6, NP, 3) and stack.dtype == np.float32
    np.testing.assert_array_equal(stack[SPD_ORDER.index("mug")], read_category(out / "mug").model)
    assert not stack[SPD_ORDER.index("bottle")].any()
    assert report["mean_points_emb"]["missing"] == ["bottle", "bowl", "camera", "laptop"]
    h5 = read_priors_h5(out / "priors.h5")
    np.testing.assert_array_equal(h5["mean_points_emb"], stack)
    np.testing.assert_array_equal(h5["mug"]["dpm"], read_category(out / "mug").dpm)
    assert h5["mug"]["count"] == 6 and json.loads(h5["attrs"]["options"])["points"] == NP


def test_same_seed_gives_identical_bytes(models, tmp_path):
    run_prior(CONFIG, models, tmp_path / "a", LocalExecutor(1))
    run_prior(CONFIG, models, tmp_path / "b", LocalExecutor(2))
    first, second = digests(tmp_path / "a"), digests(tmp_path / "b")
    assert first == second and len(first) > 10


def test_update_equals_rebuild_with_the_same_model(models, tmp_path):
    partial = tmp_path / "partial"
    for folder in category_folders(models)["mug"][:4]:
        shutil.copytree(folder, partial / "mug" / folder.name)
    out = tmp_path / "priors"
    run_prior(CONFIG, partial, out, LocalExecutor(1))
    model = read_category(out / "mug").model
    report = run_prior_update(models, out, LocalExecutor(1))
    assert report["done"] == ["mug"]
    updated = read_category(out / "mug")
    np.testing.assert_array_equal(updated.model, model)
    clouds, records = load_instances("mug", category_folders(models)["mug"], NP)
    rebuilt = DeltaStatistics.empty(NP).add(instance_deltas(model.astype(np.float64), clouds))
    np.testing.assert_allclose(updated.stats_mean, rebuilt.mean, atol=1e-6)
    np.testing.assert_allclose(updated.dpm, rebuilt.matrix(), atol=1e-6)
    assert [r["key"] for r in updated.instances] == [r["key"] for r in records]
    assert run_prior_update(models, out, LocalExecutor(1))["skipped"] == ["mug"]


def test_clear_errors(models, tmp_path):
    bad = tmp_path / "bad"
    for folder in category_folders(models)["mug"][:3]:
        shutil.copytree(folder, bad / "mug" / folder.name)
    lone = category_folders(models)["can"][0]
    shutil.copytree(lone, bad / "can" / lone.name)
    report = run_prior(CONFIG, bad, tmp_path / "p1", LocalExecutor(1))
    (failure,) = report["failed"]
    assert failure["key"] == "can" and "at least 2" in failure["reason"]

    with pytest.raises(Exception, match="points"):  # Np above the points available
        load_instances("mug", category_folders(bad)["mug"], 4 * NP)

    folders = category_folders(bad)["mug"]
    (folders[0] / "points.npy").write_bytes(b"not an array")
    metric = folders[1] / "bbox.txt"
    metric.write_text("0.05 0.1 0.05\n-0.05 0.0 -0.05\n")  # a metric, base-origin frame
    report = run_prior(CONFIG.model_copy(update={"categories": ("mug",)}), bad, tmp_path / "p2",
                       LocalExecutor(1))
    (failure,) = report["failed"]
    assert failure["path"].endswith("points.npy")
    (folders[0] / "points.npy").unlink()
    shutil.copy(folders[2] / "points.npy", folders[0] / "points.npy")
    (failure,) = run_prior(CONFIG, bad, tmp_path / "p3", LocalExecutor(1))["failed"][-1:]
    assert "mixed frames" in failure["reason"] and failure["path"].endswith(folders[1].name)

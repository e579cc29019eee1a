"""The prior stage on procedural instances: formats, update == rebuild, determinism, errors."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.categories import SPD_ORDER
from kgdata.config import NormalizeConfig, PriorConfig
from kgdata.geometry import rotation_about_y
from kgdata.io.priors import read_category, read_priors_h5
from kgdata.normalize.stage import run_normalize
from kgdata.prior.category import load_instances
from kgdata.prior.dpm import DeltaStatistics, instance_deltas
from kgdata.prior.kgm import KnowledgeGuidedModel, lloyd_kmeans
from kgdata.prior.registration import Similarity, fit_similarity
from kgdata.prior.stage import category_folders, run_prior, run_prior_update
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance
from kgdata_cli.prior import app

runner = CliRunner()
NP = 128
CONFIG = PriorConfig(points=NP, kmeans_iterations=15)


def write_meshes(root: Path, category: str, count: int, seed: int = 0) -> None:
    for k in range(count):
        mesh = generate_instance(category, unit_rng(seed, "test-prior", f"{category}/{k}"))
        path = root / category / f"{category}_{k:03d}" / "model.obj"
        path.parent.mkdir(parents=True, exist_ok=True)
        mesh.export(path)


def normalized(root: Path, src: Path, points: int = 2 * NP) -> Path:
    run_normalize(NormalizeConfig(orient="none", points=points), src, root, LocalExecutor(1))
    return root


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("raw")
    write_meshes(src, "mug", 6)
    write_meshes(src, "can", 4)
    return normalized(tmp_path_factory.mktemp("models"), src)


def digests(root: Path) -> dict[str, str]:
    """Every output except the reports (they carry timings)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "report.json"}


def test_similarity_fit_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 3))
    for about_y, rotation in ((True, rotation_about_y(0.7)),
                              (False, np.linalg.qr(rng.normal(size=(3, 3)))[0])):
        rotation = rotation * np.sign(np.linalg.det(rotation))
        truth = Similarity(1.3, rotation, np.array([0.1, -0.2, 0.3]))
        fit = fit_similarity(points, truth.apply(points), about_y=about_y)
        np.testing.assert_allclose(fit.apply(points), truth.apply(points), atol=1e-9)


def test_welford_batches_equal_one_pass():
    deltas = np.random.default_rng(1).normal(size=(9, 16, 3))
    stats = DeltaStatistics.empty(16).add(deltas[:4]).add(deltas[4:5]).add(deltas[5:])
    np.testing.assert_allclose(stats.mean, deltas.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(stats.std, deltas.std(axis=0, ddof=1), atol=1e-12)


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


def test_cli_build_and_update(models, tmp_path):
    out = tmp_path / "priors"
    result = runner.invoke(app, [str(models), "--out", str(out), "--points", str(NP),
                                 "--categories", "can", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert (out / "can" / "model.npy").is_file() and (out / "priors.h5").is_file()
    result = runner.invoke(app, ["update", str(out), str(models), "--workers", "1"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, [str(tmp_path / "nothing"), "--out", str(out)])
    assert result.exit_code == 2


@pytest.mark.parametrize("iterations", [3, 300])
def test_lloyd_kmeans_equals_scikit_learn_kmeans_from_the_same_start(iterations):
    KMeans = pytest.importorskip("sklearn.cluster").KMeans
    rng = unit_rng(0, "test", "kmeans")
    # a category-like pool: noisy surface points of a few shapes, K centres from a mean shape
    points = np.concatenate([generate_instance("mug", unit_rng(0, "kmeans", k)).sample(1500, seed=k)
                             for k in range(3)]) + rng.normal(0, 0.002, (4500, 3))
    start = generate_instance("mug", unit_rng(1, "kmeans", 0)).sample(64, seed=7)
    ours = lloyd_kmeans(points, start, iterations, rng)
    theirs = KMeans(len(start), init=start, n_init=1, max_iter=iterations, tol=0.0,
                    algorithm="lloyd").fit(points).cluster_centers_
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)

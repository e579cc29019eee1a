"""The normalize stage on every real mesh of the third-party data set."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.categories import SPD_ORDER, category, is_symmetric
from kgdata.config import NormalizeConfig
from kgdata.geometry import axis_aligned_rotations, chamfer_distance, nocs_normalize_points
from kgdata.io.models import read_model
from kgdata.mesh.load import InstanceSource, load_instance
from kgdata.normalize.stage import run_normalize

pytestmark = pytest.mark.real

UNIT_SCALE = {"m": 1.0, "cm": 0.01}


@pytest.fixture(scope="module")
def normalized(test_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("models")
    report = run_normalize(NormalizeConfig(orient="auto"), test_data / "meshes", out,
                           LocalExecutor(2))
    catalog = json.loads((test_data / "catalog.json").read_text())
    return out, report, {f"{i['category']}/{i['instance']}": i for i in catalog["instances"]}


def test_every_real_mesh_normalises_or_fails_clearly(normalized):
    out, report, catalog = normalized
    keys = set(report["done"]) | {f["key"] for f in report["failed"]}
    assert keys == set(catalog), "every catalogued instance is accounted for"
    for failure in report["failed"]:
        assert failure["reason"] and failure["path"], failure
    assert len(report["done"]) >= 0.95 * len(catalog)


def test_bbox_centred_with_unit_diagonal(normalized):
    out, report, _ = normalized
    for key in report["done"]:
        model = read_model(out / key)
        vertices = model.mesh().vertices
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6, err_msg=key)
        assert abs(np.linalg.norm(hi - lo) - 1.0) < 1e-6, key
        np.testing.assert_allclose(model.bbox, [hi, lo], atol=1e-7, err_msg=key)
        assert np.abs(model.points[:, :3]).max() <= 0.5 + 1e-6
        np.testing.assert_allclose(np.linalg.norm(model.points[:, 3:], axis=1), 1.0, atol=1e-4)


def test_metric_size_matches_stated_units(normalized, test_data):
    out, report, catalog = normalized
    checked, arbitrary = 0, []
    for key in report["done"]:
        units = catalog[key]["units"]
        meta = read_model(out / key).meta
        if units in UNIT_SCALE:
            # Independent: the raw mesh at its true unit, rotated as normalize chose, measured.
            folder = test_data / "meshes" / key
            root = folder if folder.is_dir() else test_data / catalog[key]["mesh"]
            source = InstanceSource(*key.split("/"), root)
            raw = load_instance(source).mesh
            rotation = np.asarray(meta["orientation"]["rotation"])
            oriented = raw.vertices @ rotation.T * UNIT_SCALE[units]
            true_diagonal = np.linalg.norm(np.ptp(oriented, axis=0))
            assert meta["metric_diagonal"] == pytest.approx(true_diagonal, rel=0.05), key
            assert meta["units"]["units"] == units, key
            checked += 1
        elif "arbitrary" in units or "ShapeNetSem" in units:
            arbitrary.append(key)
            if meta["units"]["source"] == "typical-size":
                assert any("units unknown" in w for w in meta["warnings"]), key
                assert meta["metric_diagonal"] == pytest.approx(
                    category(key.split("/")[0]).typical_diagonal, rel=0.05), key
            else:
                # A mesh at a plausible size in some unit (Objaverse's GoPro, about 2x its
                # real size) cannot be told from a real one by its size alone.
                assert meta["units"]["source"] == "detected", key
    implausible = {"mug/acronym_shapenetsem_mug_10f6e09036350e92b3f21f1137c3c347",
                   "camera/objaverse_26_Camera"}
    assert implausible <= set(arbitrary)
    for key in implausible:
        assert read_model(out / key).meta["units"]["source"] == "typical-size", key
    assert checked >= 35


def test_orientation_matches_spd_prior(normalized, test_data):
    """Each normalised instance matches the SPD prior best in its own orientation.

    Symmetric categories: the up axis and its sign. For cans the SPD prior cannot tell the sign
    (its two ends differ by less than the sampling noise: Chamfer ratios 1.000-1.02 between a
    real can upright and upside down, and the prior used as its own template orients only 2 of
    the 6 real cans to its liking), so for cans the up *axis* is checked, not its sign.
    """
    out, report, _ = normalized
    prior = np.load(test_data / "shape_priors/spd_object_deformnet/mean_points_emb.npy")
    reference = {name: nocs_normalize_points(prior[i]) for i, name in enumerate(SPD_ORDER)}
    rotations = axis_aligned_rotations()
    hits: dict[str, list[bool]] = {}
    for key in report["done"]:
        name = key.split("/")[0]
        if name not in reference:
            continue
        points = nocs_normalize_points(read_model(out / key).points[:, :3].astype(np.float64))
        scores = [sum(chamfer_distance(points @ r.T, reference[name])) for r in rotations]
        best = rotations[int(np.argmin(scores))]
        up = best @ [0.0, 1.0, 0.0]
        if name == "can":
            ok = bool(abs(up[1]) > 0.99)
        elif is_symmetric(name):
            ok = bool(up[1] > 0.99)
        else:
            ok = bool(np.allclose(best, np.eye(3)))
        hits.setdefault(name, []).append(ok)
    print("\norientation agreement with the SPD prior per category:",
          {c: f"{sum(v)}/{len(v)}" for c, v in hits.items()})
    rates = {c: float(np.mean(v)) for c, v in hits.items()}
    assert np.mean([x for v in hits.values() for x in v]) >= 0.8, rates
    for name, values in hits.items():
        assert sum(values) >= len(values) / 2, (name, rates)


def test_other_category_keeps_source_orientation(normalized):
    out, report, _ = normalized
    others = [k for k in report["done"] if k.startswith("other/")]
    assert others
    for key in others:
        meta = read_model(out / key).meta
        assert meta["orientation"]["method"] == "none"
        assert any("no canonical template" in w for w in meta["warnings"])
        np.testing.assert_allclose(meta["orientation"]["rotation"], np.eye(3))


def test_multi_file_instances_resolve(normalized):
    out, _, _ = normalized
    wine = read_model(out / "bottle/libero_turbosquid_wine_bottle").meta["source"]
    used = {f["path"] for f in wine["files"]}
    assert used == {"wine_bottle_red_main.obj", "wine_bottle_red_cork.obj",
                    "wine_bottle_red_logo.obj"}
    assert wine["ignored"] == {"wine_bottle_red_main_col.obj": "collision proxy"}
    mustard = read_model(out / "bottle/ycb_YcbMustardBottle").meta["source"]
    assert [f["path"] for f in mustard["files"]] == ["textured_simple_reoriented.obj"]
    assert "collision_vhacd.obj" in mustard["ignored"]


def test_loaded_mesh_watertightness_recorded(normalized, test_data):
    out, _, catalog = normalized
    meta = read_model(out / "mug/objectsim_grab_mug").meta
    assert meta["watertight"] is True
    assert isinstance(trimesh.load(out / "mug/objectsim_grab_mug/model.obj"), trimesh.Trimesh)

"""``kgdata.synth.samples``: the committed samples/ folder, written again byte for byte, messy as
promised, its manifest truthful."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from kgdata.shapes.procedural import CATEGORIES
from kgdata.synth.samples import FORMATS, UNITS, write_samples
from tests.conftest import REPO


def _sha256_tree(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# --- samples ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def written(tmp_path_factory):
    roots = [tmp_path_factory.mktemp(f"samples{i}") for i in range(2)]
    manifests = [write_samples(root, seed=0, per_category=3) for root in roots]
    return roots, manifests


def test_write_samples_is_byte_identical(written):
    (a, b), _ = written
    hashes = _sha256_tree(a)
    assert len(hashes) > 20 and hashes == _sha256_tree(b)


def test_samples_are_messy_as_promised(written):
    (root, _), (manifest, _) = written
    instances = manifest["instances"]
    assert {i["category"] for i in instances} == set(CATEGORIES) and len(instances) == 18
    assert {i["format"] for i in instances} == set(FORMATS)
    assert {i["units"] for i in instances} == set(UNITS)
    assert {i["up_axis"] for i in instances} == {"y", "z"}
    assert any(abs(i["yaw_deg"]) > 1 for i in instances)
    layouts = [i["layout"] for i in instances]
    assert layouts.count("parts") == 1 and layouts.count("file") == 1
    bare = next(i for i in instances if i["layout"] == "file")
    assert Path(bare["files"][0]).parent == Path("meshes", bare["category"])
    split = next(i for i in instances if i["layout"] == "parts")
    assert len(split["files"]) == 2 and all(f.endswith(".obj") for f in split["files"])
    background = root / "backgrounds" / "table_000"
    color = cv2.imread(str(background / "color.png"))
    depth = cv2.imread(str(background / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert color.shape == (480, 640, 3) and depth.dtype == np.uint16 and depth.ndim == 2
    assert json.loads((background / "plane.json").read_text())["normal"]


def _load_raw(root: Path, files: list[str]) -> trimesh.Trimesh:
    meshes = []
    for f in files:
        loaded = trimesh.load(root / f)
        meshes.append(loaded.to_geometry() if isinstance(loaded, trimesh.Scene) else loaded)
    return trimesh.util.concatenate(meshes)


def _check_manifest_truth(root: Path, manifest: dict) -> None:
    """Every file, mapped back by the inverse of its transform, is the canonical instance."""
    for inst in manifest["instances"]:
        mesh = _load_raw(root, inst["files"])
        to_canonical = np.linalg.inv(np.array(inst["transform_canonical_to_file"]))
        v = trimesh.transform_points(mesh.vertices, to_canonical)
        lo, hi = v.min(axis=0), v.max(axis=0)
        assert np.allclose(hi - lo, inst["extents_m"], atol=1e-5), inst["instance"]
        assert np.abs((lo + hi) / 2).max() < 1e-5, inst["instance"]
        scale = np.cbrt(np.linalg.det(np.linalg.inv(to_canonical)[:3, :3]))
        assert np.isclose(scale, 1 / inst["unit_m"]), inst["instance"]


def test_manifest_tells_the_truth(written):
    (root, _), (manifest, _) = written
    _check_manifest_truth(root, manifest)


def _assert_close_json(a, b, path="") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for key in a:
            _assert_close_json(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close_json(x, y, f"{path}/{i}")
    elif isinstance(a, float):
        assert np.isclose(a, b, rtol=1e-9, atol=1e-12), path
    else:
        assert a == b, path


def test_committed_samples_are_current_and_small(written):
    """samples/ at the repo root is write_samples(seed=0, per_category=3) and under 3 MB."""
    committed = REPO / "samples"
    manifest = json.loads((committed / "manifest.json").read_text())
    fresh = json.loads((written[0][0] / "manifest.json").read_text())
    _assert_close_json(manifest, fresh)
    _check_manifest_truth(committed, manifest)
    assert sum(p.stat().st_size for p in committed.rglob("*") if p.is_file()) < 3 * 2**20

"""Procedural shapes, templates, backgrounds and the samples folder (kgdata.synth)."""

from __future__ import annotations

import hashlib
import itertools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from kgdata.categories import SPD_ORDER, category
from kgdata.geometry import camera_rays
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import CATEGORIES, generate_instance, generate_parts
from kgdata.shapes.templates import canonical_templates, has_template
from kgdata.synth.background import CLUTTER, TABLE_TOP, make_table_background
from kgdata.synth.samples import FORMATS, UNITS, write_samples

REPO = Path(__file__).resolve().parents[1]
SEEDS = (0, 1, 2, 3, 4)


def _instance(name: str, seed: int, variant: str | None = None) -> trimesh.Trimesh:
    return generate_instance(name, unit_rng(seed, "test", name), variant)


def _points(mesh: trimesh.Trimesh, n: int = 6000) -> np.ndarray:
    """(n, 3) area-weighted surface samples (m)."""
    return np.asarray(trimesh.sample.sample_surface(mesh, n, seed=0)[0])


def _band(points: np.ndarray, lo: float, hi: float, axis: int = 1) -> np.ndarray:
    """Points whose ``axis`` coordinate lies in the fraction [lo, hi] of its range."""
    c = points[:, axis]
    a, b = c.min() + lo * np.ptp(c), c.min() + hi * np.ptp(c)
    return points[(c >= a) & (c <= b)]


def _radius(points: np.ndarray) -> np.ndarray:
    return np.hypot(points[:, 0], points[:, 2])


def _sha256_tree(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# --- shapes -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CATEGORIES)
def test_instances_are_deterministic_and_vary(name):
    a, b, other = _instance(name, 7), _instance(name, 7), _instance(name, 8)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert a.vertices.shape != other.vertices.shape or not np.allclose(a.vertices, other.vertices)


@pytest.mark.parametrize("name", CATEGORIES)
def test_instances_are_metric_centred_small_and_closed(name):
    for seed in SEEDS:
        parts = generate_parts(name, unit_rng(seed, "test", name))
        mesh = trimesh.util.concatenate(list(parts.values()))
        assert np.abs(mesh.bounds.mean(axis=0)).max() < 1e-12
        assert len(mesh.faces) <= 4000
        typical = category(name).typical_diagonal
        assert 0.4 * typical < np.linalg.norm(mesh.extents) < 2.0 * typical
        for part in parts.values():
            assert part.is_watertight and part.is_winding_consistent and part.volume > 0


def test_unknown_category_or_variant_is_refused():
    with pytest.raises(ValueError, match="category"):
        generate_instance("teapot", unit_rng(0, "test", 0))
    with pytest.raises(ValueError, match="variant"):
        generate_instance("mug", unit_rng(0, "test", 0), "jar")


@pytest.mark.parametrize("variant", [None, "bottle", "jar"])
def test_bottle_narrows_towards_the_top(variant):
    for seed in SEEDS:
        p = _points(_instance("bottle", seed, variant))
        top, bottom = _radius(_band(p, 0.92, 1.0)).max(), _radius(_band(p, 0.0, 0.08)).max()
        assert top < 0.95 * bottom


def test_bowl_opens_upwards():
    for seed in SEEDS:
        p = _points(_instance("bowl", seed))
        r_max = _radius(p).max()
        assert _radius(_band(p, 0.9, 1.0)).max() > 1.3 * _radius(_band(p, 0.0, 0.1)).max()
        upper = _band(p, 0.5, 1.0)
        assert not np.any(_radius(upper) < 0.3 * r_max)  # hollow: no surface on the axis


def test_can_is_an_upright_cylinder():
    for seed in SEEDS:
        p = _points(_instance("can", seed))
        ext = np.ptp(p, axis=0)
        assert abs(ext[0] - ext[2]) < 1e-3
        assert 0.35 < ext[1] / ext[0] < 2.1
        assert _radius(_band(p, 0.4, 0.6)).max() > 0.45 * ext[0]  # straight side, no waist


def test_mug_handle_points_to_plus_x():
    for seed in SEEDS:
        p = _points(_instance("mug", seed))
        lo, hi = p.min(axis=0), p.max(axis=0)
        axis_x = lo[0] + (hi[2] - lo[2]) / 2  # the cup's -x side and z width give its axis
        assert hi[0] - axis_x > (axis_x - lo[0]) + 0.015
        assert _radius(_band(p, 0.97, 1.0) - [axis_x, 0, 0]).min() > 0.02  # open top


def test_laptop_hinge_along_z_lid_tilted_back():
    for seed in SEEDS:
        p = _points(_instance("laptop", seed))
        ext = np.ptp(p, axis=0)
        assert ext[2] > max(ext[0], ext[1])
        base, lid_top = _band(p, 0.0, 0.03), _band(p, 0.97, 1.0)
        base_x = (base[:, 0].min() + base[:, 0].max()) / 2
        assert lid_top[:, 0].max() < base_x
        assert lid_top[:, 0].max() < base[:, 0].min()  # opening angle over 90 degrees
        assert np.ptp(base[:, 2]) > 0.95 * ext[2]  # the base spans the width


def test_camera_lens_along_plus_x_width_along_z():
    for seed in SEEDS:
        p = _points(_instance("camera", seed))
        ext = np.ptp(p, axis=0)
        assert ext[2] > max(ext[0], ext[1])
        front, back = _band(p, 0.9, 1.0, axis=0), _band(p, 0.0, 0.1, axis=0)
        assert np.ptp(front[:, 2]) < 0.7 * ext[2]  # only the lens reaches +x
        assert np.ptp(back[:, 2]) > 0.95 * ext[2]  # flat back of the body at -x


# --- templates ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", CATEGORIES)
def test_templates_are_nocs_normalised(name):
    templates = canonical_templates(name)
    assert has_template(name) and len(templates) >= 4
    for t in templates:
        assert t.shape == (2048, 3) and t.dtype == np.float32 and not t.flags.writeable
        lo, hi = t.min(axis=0).astype(float), t.max(axis=0).astype(float)
        assert np.abs((lo + hi) / 2).max() < 1e-6
        assert abs(np.linalg.norm(hi - lo) - 1.0) < 1e-6
    assert canonical_templates(name)[0] is templates[0]  # cached
    assert canonical_templates(name, n_points=256)[0].shape == (256, 3)


def test_templates_of_unknown_category_are_empty():
    assert canonical_templates("teapot") == [] and not has_template("teapot")


def _axis_rotations() -> np.ndarray:
    """(24, 3, 3) proper rotations permuting and flipping the axes; index 0 is identity."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            r = np.zeros((3, 3))
            r[range(3), perm] = signs
            if np.linalg.det(r) > 0:
                out.append(r)
    return np.array(out)


@pytest.mark.real
def test_templates_orient_the_spd_prior_as_published(test_data):
    """Oriented against each template family, the SPD prior keeps its own orientation."""
    prior = np.load(test_data / "shape_priors/spd_object_deformnet/mean_points_emb.npy")
    rotations = _axis_rotations()
    for name, points in zip(SPD_ORDER, prior, strict=True):
        lo, hi = points.min(axis=0), points.max(axis=0)
        points = (points - (lo + hi) / 2) / np.linalg.norm(hi - lo)
        tree = cKDTree(points)
        scores = np.full(len(rotations), np.inf)
        for t in canonical_templates(name):
            t_tree = cKDTree(t)
            for i, r in enumerate(rotations):
                chamfer = t_tree.query(points @ r.T)[0].mean() + tree.query(t @ r)[0].mean()
                scores[i] = min(scores[i], chamfer)
        # symmetric categories: any rotation that keeps y (can: also y flipped) is the same
        if name in ("bottle", "bowl"):
            same = rotations[:, 1, 1] == 1
        elif name == "can":
            same = np.abs(rotations[:, 1, 1]) == 1
        else:
            same = np.arange(len(rotations)) == 0
        assert scores[same].min() * 1.05 < scores[~same].min(), name


# --- background ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def frames():
    return [make_table_background(unit_rng(seed, "test", "background")) for seed in (0, 1, 2)]


def test_background_is_deterministic(frames):
    again = make_table_background(unit_rng(0, "test", "background"))
    assert np.array_equal(again.color, frames[0].color)
    assert np.array_equal(again.depth, frames[0].depth)


def test_background_depth_lies_on_the_true_plane(frames):
    for frame in frames:
        k = frame.intrinsics
        assert set(k) == {"width", "height", "fx", "fy", "cx", "cy", "depth_unit_m",
                          "depth_invalid_value", "note"}
        assert frame.color.shape == (480, 640, 3) and frame.color.dtype == np.uint8
        assert frame.depth.shape == (480, 640) and frame.depth.dtype == np.uint16
        normal, offset = np.array(frame.plane["normal"]), frame.plane["offset"]
        assert abs(np.linalg.norm(normal) - 1) < 1e-12 and 0.5 <= offset <= 0.9
        pitch = np.rad2deg(np.arcsin(-normal[2]))  # optical axis below the horizon
        assert 30 <= pitch <= 55
        rays = camera_rays(k["width"], k["height"], k["fx"], k["fy"], k["cx"], k["cy"])
        table = frame.labels == TABLE_TOP
        assert table.mean() > 0.2
        expected_mm = -offset / (rays[table] @ normal) * 1000
        assert np.abs(frame.depth[table] - expected_mm).max() <= 1.0
        clutter = frame.labels == CLUTTER
        assert clutter.any()
        above = rays[clutter] * frame.depth[clutter, None] / 1000 @ normal + offset
        # boxes stand on the table (bottom edge within the 1 mm depth rounding), rising from it
        assert above.min() > -1e-3 and np.median(above) > 0.01
        assert np.all(frame.depth[frame.labels > 0] > 0)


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

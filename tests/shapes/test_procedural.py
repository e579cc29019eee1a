"""``kgdata.shapes.procedural``: the six categories' procedural instances."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kgdata.categories import category
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import CATEGORIES, generate_instance, generate_parts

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

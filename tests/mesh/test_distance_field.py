"""``kgdata.mesh.distance_field``: the surface lattice covers every triangle, and its distance
bounds hold against trimesh's closest points."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kgdata.mesh.distance_field import distance_field, surface_lattice
from kgdata.shapes.procedural import generate_instance


def test_surface_lattice_covers_every_triangle():
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.icosphere(1, 0.1)
    cover = 0.004
    lattice = surface_lattice(mesh.vertices, mesh.faces, cover)
    probes, _ = trimesh.sample.sample_surface(mesh, 5000, seed=rng.integers(1 << 31))
    nearest = np.min(np.linalg.norm(probes[:, None] - lattice[None], axis=2), axis=1)
    assert nearest.max() <= cover


@pytest.mark.parametrize("category", ["mug", "bowl", "bottle"])
def test_distance_bounds_hold_against_trimesh(category):
    rng = np.random.default_rng(1)
    mesh = generate_instance(category, rng)
    mesh.apply_scale(0.15 / np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    field = distance_field(mesh, 0.002, 0.01).scaled(1.3)
    scaled = mesh.copy()
    scaled.apply_scale(1.3)
    low, high = scaled.bounds
    points = rng.uniform(low - 0.03, high + 0.03, (3000, 3))
    surface = trimesh.sample.sample_surface(scaled, 1000, seed=2)[0]
    points = np.vstack([points, surface + rng.normal(0, 0.002, surface.shape)])
    _, exact, _ = trimesh.proximity.closest_point(scaled, points)
    lower, upper = field.bounds(points)
    assert (lower <= exact + 1e-9).all() and (exact <= upper + 1e-9).all()
    assert np.median(upper - lower) < 0.01  # bounds tight enough to decide

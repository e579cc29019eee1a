"""Validation and repair of loaded meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from kgdata.errors import InputError

# Faces smaller than this fraction of the mean face area count as degenerate.
_DEGENERATE_AREA_FRACTION = 1e-12


def validate_mesh(mesh: trimesh.Trimesh, path: str | Path) -> None:
    """Reject meshes that cannot be normalised.

    Raises
    ------
    InputError
        Non-finite vertices, no faces, face indices out of range, or zero surface area.
    """
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    if len(vertices) == 0 or len(faces) == 0:
        raise InputError(path, "mesh is empty (no vertices or no faces)")
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise InputError(path, f"{bad} vertices have NaN or infinite coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(path, "face indices refer to vertices that do not exist (truncated file?)")
    if not float(mesh.area) > 0.0:
        raise InputError(path, "mesh has zero surface area (all faces degenerate)")
    if float(np.ptp(vertices, axis=0).max()) <= 0.0:
        raise InputError(path, "mesh has zero extent")


def repair_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, dict[str, int | bool]]:
    """Repair what can be repaired and say what was done.

    Merges coincident vertices, drops degenerate and duplicate faces and unreferenced vertices,
    and makes the winding consistent with outward normals where the surface allows it.

    Returns
    -------
    mesh
        A repaired copy, ``(V, 3) float64`` vertices.
    repairs
        Counts of what changed: ``merged_vertices``, ``degenerate_faces``, ``duplicate_faces``,
        ``unreferenced_vertices``, and ``winding_fixed``.
    """
    mesh = trimesh.Trimesh(vertices=np.asarray(mesh.vertices, dtype=np.float64),
                           faces=np.asarray(mesh.faces), process=False)
    repairs: dict[str, int | bool] = {}

    n_vertices = len(mesh.vertices)
    mesh.merge_vertices()
    repairs["merged_vertices"] = n_vertices - len(mesh.vertices)

    areas = mesh.area_faces
    keep = areas > _DEGENERATE_AREA_FRACTION * max(float(areas.mean()), 1e-300)
    repairs["degenerate_faces"] = int((~keep).sum())
    mesh.update_faces(keep)

    n_faces = len(mesh.faces)
    mesh.update_faces(mesh.unique_faces())
    repairs["duplicate_faces"] = n_faces - len(mesh.faces)

    n_vertices = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    repairs["unreferenced_vertices"] = n_vertices - len(mesh.vertices)

    faces_before = mesh.faces.copy()
    trimesh.repair.fix_normals(mesh, multibody=True)
    repairs["winding_fixed"] = bool(not np.array_equal(faces_before, mesh.faces))
    return mesh, repairs

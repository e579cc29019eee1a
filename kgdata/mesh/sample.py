"""Surface point sampling: area-weighted samples thinned by farthest point sampling."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

#: Area-weighted samples drawn per output point before farthest point thinning.
OVERSAMPLING = 4


def sample_surface(mesh: trimesh.Trimesh, count: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform samples on a mesh surface.

    Returns
    -------
    points
        (count, 3) float64, in the mesh's frame and units.
    normals
        (count, 3) float64 unit normals of the faces the points lie on.
    """
    points, face_index = trimesh.sample.sample_surface(mesh, count, seed=rng)
    return np.asarray(points), np.asarray(mesh.face_normals[face_index])


def farthest_point_indices(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` points chosen by farthest point sampling, starting at index 0.

    Parameters
    ----------
    points
        (N, 3) points, N >= count.

    Returns
    -------
    (count,) int64 indices into ``points``, deterministic for equal input.
    """
    if count >= len(points):
        return np.arange(len(points))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    cloud.normals = o3d.utility.Vector3dVector(
        np.arange(len(points), dtype=np.float64)[:, None].repeat(3, axis=1))
    # open3d keeps per-point attributes through the thinning: the "normals" carry the indices.
    thinned = cloud.farthest_point_down_sample(count)
    return np.asarray(thinned.normals)[:, 0].round().astype(np.int64)


def sample_points_with_normals(mesh: trimesh.Trimesh, count: int,
                               rng: np.random.Generator) -> np.ndarray:
    """Evenly spread surface points with normals.

    Draws ``OVERSAMPLING * count`` area-weighted samples and keeps ``count`` of them by farthest
    point sampling, so the points cover thin parts (handles, lids) without clumping.

    Returns
    -------
    (count, 6) float32: ``[x, y, z, nx, ny, nz]``.
    """
    points, normals = sample_surface(mesh, OVERSAMPLING * count, rng)
    keep = farthest_point_indices(points, count)
    return np.hstack([points[keep], normals[keep]]).astype(np.float32)

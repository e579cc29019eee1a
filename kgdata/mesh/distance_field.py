"""Unsigned distance to a mesh's surface on a grid, with rigorous bounds.

The grid stores, at every node g, the distance e(g) from g to the nearest node that holds a
surface sample. The samples lie on a per-triangle barycentric lattice fine enough that every
surface point is within ``rho`` of one (a point of a triangle is within its longest edge / sqrt 3
of a corner, applied to the lattice's sub-triangles), and a sample is within h sqrt(3) / 2 of its
node (h the spacing). So the true distance u(g) to the surface satisfies

    e(g) - h sqrt(3) / 2 - rho  <=  u(g)  <=  e(g) + h sqrt(3) / 2

and, u being 1-Lipschitz, at any point q with nearest node g the same bounds hold widened by
|q - g| (also for q off the grid, where g is the clipped node). A certificate built on these
bounds can only be wrong by a floating-point hair, which :data:`ROUNDING` covers. Nodes that the
shell of sample nodes encloses are stored negative: they lie inside the surface, and so does
any point whose lower bound from such a node is positive.

The field is built once per model in its NOCS frame (scale-free) and scaled per instance
(:meth:`DistanceField.scaled`); the Euclidean distance transform is scipy's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import trimesh
from scipy import ndimage

#: Extra slack (same unit as the field) against float32 rounding in the bounds.
ROUNDING = 1e-6


def surface_lattice(vertices: np.ndarray, faces: np.ndarray, cover: float) -> np.ndarray:
    """Points on the triangles such that every surface point is within ``cover`` of one.

    Triangle t is cut into n_t^2 sub-triangles (n_t = ceil(longest edge / (cover sqrt 3))) and
    the corners of those are returned: (P, 3) float64, corners shared by triangles repeated.
    """
    corners = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]  # (F, 3, 3)
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    cuts = np.maximum(np.ceil(edges / (cover * np.sqrt(3.0))), 1).astype(np.int64)
    points = []
    for n in np.unique(cuts):  # one barycentric lattice per subdivision count
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        weights = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=1) / n  # (L, 3)
        points.append(np.einsum("lk,fkd->fld", weights, corners[cuts == n]).reshape(-1, 3))
    return np.concatenate(points)


@dataclass(frozen=True)
class DistanceField:
    """Bounds on the unsigned distance to a surface (see the module docstring).

    Attributes
    ----------
    origin
        (3,) position of node (0, 0, 0).
    spacing
        Node spacing h.
    values
        (X, Y, Z) float32 e(g), negative at nodes enclosed by the surface (inside the solid).
    slack_low, slack_high
        u(g) >= e(g) - slack_low and u(g) <= e(g) + slack_high at the nodes.
    surface_bounds
        (2, 3) the surface's axis-aligned bounds (u(q) >= the distance from q to them).
    value_scale
        Distances are ``values * value_scale`` (a scaled field shares the unscaled grid).
    """

    origin: np.ndarray
    spacing: float
    values: np.ndarray
    slack_low: float
    slack_high: float
    surface_bounds: np.ndarray
    value_scale: float = 1.0  # distances are values * value_scale

    def scaled(self, scale: float) -> DistanceField:
        """The field of the surface scaled by ``scale`` about the origin of its frame."""
        return replace(self, origin=self.origin * scale, spacing=self.spacing * scale,
                       values=self.values, slack_low=self.slack_low * scale,
                       slack_high=self.slack_high * scale,
                       surface_bounds=self.surface_bounds * scale,
                       value_scale=self.value_scale * scale)

    def bounds(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds (N,) on the distance from (N, 3) points to the surface."""
        points = np.asarray(points, np.float64)
        index = np.rint((points - self.origin) / self.spacing)
        np.clip(index, 0, np.asarray(self.values.shape) - 1, out=index)
        node = self.origin + index * self.spacing
        away = np.linalg.norm(points - node, axis=1)
        idx = index.astype(np.intp)
        value = np.abs(self.values[idx[:, 0], idx[:, 1], idx[:, 2]]).astype(np.float64) \
            * self.value_scale
        outside = np.maximum(np.maximum(self.surface_bounds[0] - points,
                                        points - self.surface_bounds[1]), 0.0)
        lower = np.maximum(value - self.slack_low - away, np.linalg.norm(outside, axis=1))
        upper = value + self.slack_high + away
        return lower - ROUNDING * self.value_scale, upper + ROUNDING * self.value_scale


def distance_field(mesh: trimesh.Trimesh, spacing: float, margin: float) -> DistanceField:
    """The field of ``mesh``'s surface on a grid of ``spacing`` reaching ``margin`` beyond it.

    Memory: one float32 per node, (extent + 2 margin) / spacing nodes per axis.
    """
    vertices = np.asarray(mesh.vertices, np.float64)
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    origin = low - margin
    shape = np.ceil((high + margin - origin) / spacing).astype(np.int64) + 1
    cover = spacing / 2.0
    samples = surface_lattice(vertices, mesh.faces, cover)
    index = np.clip(np.rint((samples - origin) / spacing).astype(np.int64), 0, shape - 1)
    marked = np.zeros(tuple(shape), bool)
    marked[index[:, 0], index[:, 1], index[:, 2]] = True
    values = ndimage.distance_transform_edt(~marked, sampling=spacing).astype(np.float32)
    # nodes the marked shell encloses (no 6-connected path out) are inside the solid; a leaky
    # shell only hides inside nodes, never claims outside ones
    values[ndimage.binary_fill_holes(marked) & ~marked] *= -1.0
    half_diagonal = spacing * np.sqrt(3.0) / 2.0
    return DistanceField(origin, float(spacing), values, half_diagonal + cover, half_diagonal,
                         np.stack([low, high]))

"""A uniform grid of a mesh's triangles: which triangles each cell's box may touch.

Cell (i, j, k) spans ``origin + spacing * [i, i+1] x [j, j+1] x [k, k+1]``; a triangle is listed
in every cell its axis-aligned bounds overlap (a superset of the cells it crosses). The lists
are stored compressed (CSR): the triangles of cell c are ``items[start[c]:start[c + 1]]``, with
c = (i * ny + j) * nz + k. Built once per model in its NOCS frame and scaled per instance.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class TriangleGrid:
    """Triangles by cell (see the module docstring).

    Attributes
    ----------
    vertices, faces
        (V, 3) float64 and (F, 3) int32 of the mesh.
    bounds
        (F, 6) float64 each triangle's low and high corner.
    origin, spacing, shape
        (3,) corner of cell (0, 0, 0), the cell size and (3,) int64 cells per axis.
    start, items
        (X*Y*Z + 1,) int64 offsets and (K,) int32 triangle indices.
    """

    vertices: np.ndarray
    faces: np.ndarray
    bounds: np.ndarray
    origin: np.ndarray
    spacing: float
    shape: np.ndarray
    start: np.ndarray
    items: np.ndarray

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.vertices, self.faces, self.bounds, self.start,
                                      self.items))

    def scaled(self, scale: float) -> TriangleGrid:
        """The grid of the mesh scaled by ``scale`` about the origin of its frame."""
        return replace(self, vertices=self.vertices * scale, bounds=self.bounds * scale,
                       origin=self.origin * scale,
                       spacing=self.spacing * scale)


def triangle_grid(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> TriangleGrid:
    """The :class:`TriangleGrid` of a mesh with cells of ``spacing``."""
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int32)
    corners = vertices[faces]
    origin = vertices.min(axis=0)
    shape = np.floor((vertices.max(axis=0) - origin) / spacing).astype(np.int64) + 1
    low = np.clip(np.floor((corners.min(axis=1) - origin) / spacing).astype(np.int64), 0,
                  shape - 1)
    high = np.clip(np.floor((corners.max(axis=1) - origin) / spacing).astype(np.int64), 0,
                   shape - 1)
    span = high - low + 1
    count = span.prod(axis=1)
    triangle = np.repeat(np.arange(len(faces), dtype=np.int32), count)
    # the k-th cell of triangle t: a mixed-radix count over its span
    k = np.arange(len(triangle)) - np.repeat(np.cumsum(count) - count, count)
    sz, sy = span[triangle, 2], span[triangle, 1]
    cell = low[triangle] + np.stack([k // (sz * sy), (k // sz) % sy, k % sz], axis=1)
    flat = (cell[:, 0] * shape[1] + cell[:, 1]) * shape[2] + cell[:, 2]
    order = np.argsort(flat, kind="stable")
    start = np.zeros(int(shape.prod()) + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=int(shape.prod())), out=start[1:])
    bounds = np.hstack([corners.min(axis=1), corners.max(axis=1)])
    return TriangleGrid(vertices, faces, bounds, origin, float(spacing), shape, start,
                        triangle[order])

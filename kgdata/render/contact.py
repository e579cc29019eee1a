"""Contact occlusion between the placed objects and the table: the ambient light an object
takes from the table around its foot, and the table from the object's foot.

An object standing on the table hides part of the sky (the room's ambient light, which comes
from above: :class:`kgdata.render.shading.Lighting`) from the table next to it, so a real
object sits in a soft dark ring that the sun's shadow does not explain (under a diffuse
light it is the only shadow there is). Each object is taken as an upright cylinder of its
footprint's area (radius ``r``) and height ``h``; a table point at distance ``d`` from the
footprint outline sees the cylinder over an azimuth of ``2 asin(r / (r + d))`` and up to the
elevation ``atan(h / d)``, and a cosine-weighted sky loses ``sin²`` of the elevation in each
azimuth it hides, so the share of the ambient light it loses is

    occlusion(d) = asin(r / (r + d)) / π · h² / (h² + d²)

(one half at the foot, falling off over about the footprint's radius). The crevice is
symmetric: an object point at height ``d`` above the table loses the same share (the
table and the darkened ring hide and dim its lower sky). Distances to the outline are read
from a distance transform of the footprint rasterised on the plane (``CELL_M`` cells), so a
mug's handle or a box's corner shapes its ring. Only the colour changes: masks, depth and
NOCS maps never see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from kgdata.compiled import listen
from kgdata.render.background import Plane

listen()  # count this process's compilations of the kernel below

#: Finest cell (m) of the plane grid the footprint is rasterised on.
CELL_M = 0.002
#: Most cells per side of that grid (coarser cells for large footprints).
GRID_CELLS = 256
#: The ring is computed up to this many footprint radii from the outline (occlusion there
#: is about 2 % of the ambient light, under 1 % of the table's irradiance at ``contact``).
REACH_RADII = 3.0
#: Pixel step of the grid :func:`table_open_sky` computes the ring on.
GRID_STEP = 4


def occlusion(distance: np.ndarray, radius: float, height: float) -> np.ndarray:
    """Share (N,) float32 in [0, 0.5] of the ambient light hidden by an upright cylinder of
    ``radius`` and ``height`` (m) from points at ``distance`` (N,) m from its outline (0 at
    the outline)."""
    d = np.maximum(np.asarray(distance, np.float32), np.float32(0.0))
    r, h = np.float32(max(radius, 1e-4)), np.float32(max(height, 1e-4))
    return (np.arcsin(r / (r + d)) / np.float32(np.pi) * (h * h) / (h * h + d * d)
            ).astype(np.float32)


@dataclass
class Footprint:
    """An object's foot on the table.

    Attributes
    ----------
    outline
        (K, 2) plane coordinates (m, :meth:`Plane.to_plane_coords`) of the convex outline.
    radius
        Radius (m) of the disk of the outline's area.
    height
        Height (m) of the object above the table.
    """

    outline: np.ndarray
    radius: float
    height: float


def footprint(outline_points: np.ndarray, top: float, plane: Plane) -> Footprint:
    """The :class:`Footprint` of an object whose outline (K, 3) camera-frame points lie on
    the plane, ``top`` m high."""
    outline = plane.to_plane_coords(np.asarray(outline_points, np.float64))
    hull = cv2.convexHull(outline.astype(np.float32)).reshape(-1, 2)
    area = float(cv2.contourArea(hull)) if len(hull) >= 3 else 0.0
    return Footprint(hull.astype(np.float64), float(np.sqrt(area / np.pi)), float(top))


def table_occlusion(points: np.ndarray, foot: Footprint) -> np.ndarray:
    """:func:`occlusion` (N,) float32 of table points at plane coordinates ``points`` (N, 2)
    by one object; 0 beyond ``REACH_RADII`` radii of its outline."""
    out = np.zeros(len(points), np.float32)
    near, values = _near_occlusion(np.asarray(points), foot)
    out[near] = values
    return out


def _near_occlusion(points: np.ndarray, foot: Footprint) -> tuple[np.ndarray, np.ndarray]:
    """The points (indices into ``points`` (N, 2)) on the grid of ``foot``'s distance
    transform and their :func:`occlusion` (0 at ``REACH_RADII`` radii and beyond); the
    other points' is 0."""
    if foot.radius <= 0 or len(points) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    reach = REACH_RADII * foot.radius
    lo = foot.outline.min(axis=0) - reach
    extent = float((foot.outline.max(axis=0) + reach - lo).max())
    cell = max(CELL_M, extent / GRID_CELLS)
    size = int(np.ceil(extent / cell)) + 1
    inside = np.ones((size, size), np.uint8)
    corners = np.round((foot.outline - lo) / cell).astype(np.int32)
    cv2.fillConvexPoly(inside, corners, 0)
    # the fill stays within its corners' rows
    near, d = _outline_distance(np.ascontiguousarray(points, np.float64), lo, cell, inside,
                                int(corners[:, 1].min()), int(corners[:, 1].max()))
    return near, np.where(d < reach, occlusion(d, foot.radius, foot.height), np.float32(0.0))


@numba.njit(cache=True)
def _outline_distance(points, lo, cell, inside, first, last):
    """The points (indices into ``points`` (N, 2), plane coordinates) on the grid of cells
    ``cell`` m from ``lo`` (2,) that ``inside`` (S, S) uint8 covers (row: second coordinate),
    and their distance (float32, m) to the nearest cell of the footprint (``inside`` 0, all
    in rows ``first`` to ``last``), cell centre to cell centre: the exact Euclidean distance
    transform there, as scipy's ``distance_transform_edt`` gives it (float64, then float32
    times ``cell``; cv2's, DIST_MASK_PRECISE in 5.1, differs in the last bits from one call
    to the next on the same image, so frames were not reproducible), computed only at those
    points (scipy's on the whole grid took most of the contact time of a frame)."""
    size = inside.shape[1]
    far = 4 * size  # farther (cells) than any cell of the grid
    rows = last - first + 1
    # per footprint row, the squared distance (cells) along it to its nearest footprint cell
    along = np.empty((rows, size), np.int64)
    for r in range(rows):
        seen = -far
        for c in range(size):
            if inside[first + r, c] == 0:
                seen = c
            along[r, c] = c - seen
        seen = 2 * far
        for c in range(size - 1, -1, -1):
            if inside[first + r, c] == 0:
                seen = c
            along[r, c] = min(along[r, c], seen - c)
    along *= along
    across = along.T.copy()  # column by column: a point reads one column
    near = np.empty(len(points), np.int64)
    distance = np.empty(len(points), np.float32)
    count = 0
    for i in range(len(points)):
        fx = np.floor((points[i, 0] - lo[0]) / cell)
        fy = np.floor((points[i, 1] - lo[1]) / cell)
        if not (0 <= fx < size and 0 <= fy < size):
            continue
        x, y = int(fx), int(fy)
        # every footprint row: a loop without exits vectorises (faster than stopping at the
        # rows that cannot be nearer)
        best = far * far
        column = across[x]
        for r in range(rows):
            best = min(best, (first + r - y) ** 2 + column[r])
        near[count] = i
        distance[count] = np.float32(np.sqrt(np.float64(best))) * np.float32(cell)
        count += 1
    return near[:count], distance[:count]


def object_visibility(points: np.ndarray, owners: np.ndarray, feet: list[Footprint | None],
                      plane: Plane, strength: float) -> np.ndarray:
    """Ambient visibility (M,) float32 of object points (M, 3) (camera frame) of objects
    ``owners`` (M,) (indices into ``feet``; ``None``: not shown): ``1 − strength ·
    occlusion(height above the table)``."""
    out = np.ones(len(points), np.float32)
    height = plane.signed_distance(np.asarray(points, np.float64)).astype(np.float32)
    for k, foot in enumerate(feet):
        mine = owners == k
        if foot is not None and mine.any():
            out[mine] -= np.float32(strength) * occlusion(height[mine], foot.radius,
                                                           foot.height)
    return out


@dataclass
class TableGrid:
    """The table's points on the ``GRID_STEP`` grid of a background (fixed per background:
    :func:`table_grid`).

    Attributes
    ----------
    table
        (h, w) bool: grid pixels with depth within the tolerance of the plane.
    coords
        (N, 2) float64 plane coordinates (:meth:`Plane.to_plane_coords`) of those pixels.
    shape
        (H, W) of the image.
    """

    table: np.ndarray
    coords: np.ndarray
    shape: tuple[int, int]


def table_grid(depth: np.ndarray, rays: np.ndarray, plane: Plane,
               tolerance: float) -> TableGrid:
    """The :class:`TableGrid` of background ``depth`` (H, W) (m, 0 = none; ``rays`` (H, W,
    3) at z = 1): the pixels within ``tolerance`` m of ``plane``."""
    small_depth = depth[::GRID_STEP, ::GRID_STEP]
    points = rays[::GRID_STEP, ::GRID_STEP] * small_depth[..., None]
    table = (small_depth > 0) & (np.abs(plane.signed_distance(points)) < tolerance)
    return TableGrid(table, plane.to_plane_coords(points[table].astype(np.float64)),
                     depth.shape)


def table_open_sky(depth: np.ndarray | None, rays: np.ndarray | None,
                   feet: list[Footprint | None], plane: Plane | None, tolerance: float | None,
                   grid: TableGrid | None = None) -> np.ndarray:
    """Share (H, W) float32 of the ambient light the table keeps under all the objects,
    ``Π (1 − occlusion_k)``, 1 off the table: on the pixels of the background ``depth`` (H, W)
    (m, 0 = none; ``rays`` (H, W, 3) at z = 1) within ``tolerance`` m of the plane (or on
    ``grid``, the background's :func:`table_grid`, when given: the other arguments are then
    not read). The ring is smooth over many pixels: it is computed on every ``GRID_STEP``-th
    pixel and resized (bilinear) to the image."""
    if grid is None:
        grid = table_grid(depth, rays, plane, tolerance)
    open_sky = np.ones(grid.table.shape, np.float32)
    kept = np.ones(len(grid.coords), np.float32)
    for foot in feet:
        if foot is not None:  # the other points keep theirs (times 1)
            near, values = _near_occlusion(grid.coords, foot)
            kept[near] *= np.float32(1.0) - values
    open_sky[grid.table] = kept
    return cv2.resize(open_sky, (grid.shape[1], grid.shape[0]),
                      interpolation=cv2.INTER_LINEAR)

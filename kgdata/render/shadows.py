"""Shadows of the placed objects under the dominant (sun) light.

The test is the ray cast of the issue, rasterised: a point is in shadow when the ray from it
towards the light hits an object. All rays of a directional light are parallel, so one
orthographic depth pass along the light (:meth:`SceneRenderer.render_light_depth`) answers
them all: a point at depth ``t`` along the light is occluded when the first surface on its ray
is nearer than ``t − bias``. The sun is an area light of angular radius ``α``: a receiver at
distance ``Δ = t − t_blocker`` behind its blocker sees a penumbra of radius ``Δ·tan α``, so the
visible fraction is the share of ``SAMPLES`` rays (a fixed disk pattern of that radius) that
reach the light (percentage-closer filtering with the penumbra of the area light).

Receivers are the background pixels (darkened by the share of the table's irradiance the sun
gives, under the same light set as the objects) and the object pixels (the sun term of their
shading is scaled by the visible fraction: self-shadows and shadows on each other). Masks,
depth and NOCS maps never see shadows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numba
import numpy as np

from kgdata.compiled import listen

listen()  # count this process's compilations of the kernels below

#: Rays per receiver for the soft shadow (a golden-angle disk pattern).
SAMPLES = 12
#: Margin (m) around the objects' bounding spheres covered by the light's view.
_MARGIN = 0.02
#: Shadow-map size relative to the output image: at 0.5 a texel spans about two image pixels
#: of the table (the view covers the objects only), finer than the penumbra's softening.
MAP_SCALE = 0.5


def disk_pattern(count: int = SAMPLES) -> np.ndarray:
    """(count, 2) offsets filling the unit disk evenly (golden-angle spiral)."""
    k = np.arange(count) + 0.5
    radius = np.sqrt(k / count)
    angle = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])


def light_from_camera(direction: np.ndarray, center: np.ndarray, distance: float) -> np.ndarray:
    """(4, 4) camera -> light frame: +z along ``direction`` (the way light travels), origin
    ``distance`` before ``center`` (3,) on the ray through it."""
    z = np.asarray(direction, float) / np.linalg.norm(direction)
    seed = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(seed, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rotation = np.stack([x, y, z])
    origin = np.asarray(center, float) - z * distance
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, -rotation @ origin
    return transform


@dataclass
class ShadowMap:
    """A depth pass along the light.

    Attributes
    ----------
    depth
        (H, W) float32 distance (m) of the first surface along the light, 0 = none.
    transform
        (4, 4) camera -> light frame.
    half
        (2,) half extents (m) of the view along light x and y.

    The map is not changed once made: :func:`blockers` keeps what it finds in it.
    """

    depth: np.ndarray
    transform: np.ndarray
    half: np.ndarray
    _blockers: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def texel(self) -> float:
        """Size of one texel (m), the larger of the two axes."""
        h, w = self.depth.shape
        return float(max(2 * self.half[0] / w, 2 * self.half[1] / h))


def shadow_map(renderer, direction: np.ndarray, centers: np.ndarray,
               radii: np.ndarray) -> ShadowMap:
    """Render the depth of the objects along ``direction``.

    centers: (N, 3) camera-frame centres of the shown objects' bounding spheres, radii (N,) m.
    """
    center = centers.mean(axis=0)
    reach = float((np.linalg.norm(centers - center, axis=1) + radii).max()) + _MARGIN
    transform = light_from_camera(direction, center, reach + 0.05)
    w, h = max(round(renderer.width * MAP_SCALE), 1), max(round(renderer.height * MAP_SCALE), 1)
    half = np.array([reach * max(1.0, w / h), reach * max(1.0, h / w)])
    depth = renderer.render_light_depth(transform, half[0], half[1], 0.01, 2 * reach + 0.1,
                                        size=(w, h))
    return ShadowMap(depth, transform, half)


def light_texels(points: np.ndarray, shadow: ShadowMap) -> tuple[np.ndarray, np.ndarray]:
    """Shadow-map (row, column) coordinates (N,) float32 of camera-frame ``points`` (N, 3)
    (texel centres at integers)."""
    h, w = shadow.depth.shape
    # column by column: an (N, 3) @ (3, 3) matmul goes through BLAS, slow here for large N
    p = np.asarray(points, np.float32)
    m = shadow.transform.astype(np.float32)
    x = p[:, 0] * m[0, 0] + p[:, 1] * m[0, 1] + p[:, 2] * m[0, 2] + m[0, 3]
    y = p[:, 0] * m[1, 0] + p[:, 1] * m[1, 1] + p[:, 2] * m[1, 2] + m[1, 3]
    col = (x + np.float32(shadow.half[0])) * np.float32(w / (2 * shadow.half[0])) - 0.5
    row = (y + np.float32(shadow.half[1])) * np.float32(h / (2 * shadow.half[1])) - 0.5
    return row, col


def shadow_window(shadow: ShadowMap, radius_rad: float) -> tuple[int, int, int, int, int] | None:
    """The texels a receiver must fall in to be shadowed: ``(r_lo, r_hi, c_lo, c_hi,
    reach_px)``, the objects' part of the map grown by the largest penumbra ``reach_px``
    (texels); ``None`` when the map is empty."""
    occupied = shadow.depth > 0
    rows = np.flatnonzero(occupied.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(occupied.any(axis=0))
    h, w = shadow.depth.shape
    reach_px = int(np.clip(np.ceil(0.5 * np.tan(radius_rad) / shadow.texel), 1, 24))
    return (max(rows[0] - reach_px, 0), min(rows[-1] + reach_px + 1, h),
            max(cols[0] - reach_px, 0), min(cols[-1] + reach_px + 1, w), reach_px)


@dataclass
class Blockers:
    """The blockers around the texels of a shadow map's :func:`shadow_window`, for a sun radius.

    Attributes
    ----------
    window
        :func:`shadow_window`: ``(r_lo, r_hi, c_lo, c_hi, reach_px)``.
    occupied
        (h, w) float32 the map over the window, ``inf`` = no object.
    nearest, farthest
        (reach_px, h, w) float32: ``[k - 1]`` the nearest and the farthest blocker within
        ``k`` texels (``occupied`` eroded, dilated with ``inf`` outside the window).
    """

    window: tuple[int, int, int, int, int]
    occupied: np.ndarray
    nearest: np.ndarray
    farthest: np.ndarray


def blockers(shadow: ShadowMap, radius_rad: float) -> Blockers | None:
    """The :class:`Blockers` of ``shadow`` for the sun's angular radius ``radius_rad``, found
    once per map and radius (a frame's object pixels and table receivers read the same);
    ``None`` when the map is empty."""
    key = float(radius_rad)
    if key not in shadow._blockers:
        window = shadow_window(shadow, radius_rad)
        found = None
        if window is not None:
            r_lo, r_hi, c_lo, c_hi, reach_px = window
            crop = shadow.depth[r_lo:r_hi, c_lo:c_hi]
            occupied = np.where(crop > 0, crop, np.inf).astype(np.float32)
            nearest = np.empty((reach_px,) + occupied.shape, np.float32)
            farthest = np.empty_like(nearest)
            for k in range(1, reach_px + 1):
                square = np.ones((2 * k + 1,) * 2, np.uint8)
                nearest[k - 1] = cv2.erode(occupied, square)
                farthest[k - 1] = cv2.dilate(occupied, square, borderType=cv2.BORDER_CONSTANT,
                                             borderValue=float("inf"))
            found = Blockers(window, occupied, nearest, farthest)
        shadow._blockers[key] = found
    return shadow._blockers[key]


def visibility(points: np.ndarray, shadow: ShadowMap, radius_rad: float,
               bias: float | None = None, index: np.ndarray | None = None) -> np.ndarray:
    """Fraction (N,) float32 in [0, 1] of the sun's disk that camera-frame ``points`` (N, 3) see,
    or (M,) that ``points[index]`` see (``index`` (M,) int64).

    ``radius_rad``: the sun's angular radius (0 = hard shadows). Each point's value depends
    on that point and the map only.

    Rays are sampled only where they can disagree: a receiver's rays land in the window of
    ``floor(radius) + 1`` texels around its texel, so no blocker nearer than the receiver in
    that window (the nearest blocker, an erosion of the map) means every ray is unblocked, and
    only such blockers there (the farthest, a dilation, empty outside the map) means every ray
    is blocked: the values the rays give, without sampling them.
    """
    index = np.arange(len(points)) if index is None else index
    out = np.ones(len(index), np.float32)
    # work on the part of the map the objects cover, grown by the largest penumbra
    found = blockers(shadow, radius_rad)
    if len(index) == 0 or found is None:
        return out
    texel = shadow.texel
    bias = 2.0 * texel + 0.003 if bias is None else bias
    h, w = shadow.depth.shape
    scale = np.array([w / (2 * shadow.half[0]), h / (2 * shadow.half[1])], np.float32)
    _sample_disk(np.ascontiguousarray(points, np.float32), index,
                 shadow.transform.astype(np.float32), shadow.half.astype(np.float32), scale,
                 np.array(found.window[:4], np.int64), found.occupied, found.nearest,
                 found.farthest, np.float32(bias), float(np.tan(radius_rad)), texel,
                 disk_pattern(), out)
    return out


@numba.njit(cache=True)
def _sample_disk(points, index, transform, half, scale, window, occupied, nearest, farthest,
                 bias, tan_radius, texel, offsets, out):
    """:func:`visibility`'s loop over ``points[index]``: sets ``out`` of those that have a
    blocker within the largest penumbra (float32 as :func:`light_texels`, the penumbra radius
    in float64)."""
    r_lo, r_hi, c_lo, c_hi = window[0], window[1], window[2], window[3]
    reach_px, h, w = nearest.shape
    m, flat = transform, occupied.ravel()
    for i in range(len(index)):
        p0, p1, p2 = points[index[i], 0], points[index[i], 1], points[index[i], 2]
        x = p0 * m[0, 0] + p1 * m[0, 1] + p2 * m[0, 2] + m[0, 3]
        y = p0 * m[1, 0] + p1 * m[1, 1] + p2 * m[1, 2] + m[1, 3]
        col = (x + half[0]) * scale[0] - np.float32(0.5)
        row = (y + half[1]) * scale[1] - np.float32(0.5)
        if not (row >= r_lo - 0.5 and row < r_hi - 0.5 and col >= c_lo - 0.5
                and col < c_hi - 0.5):
            continue
        r = min(max(int(np.rint(row)), r_lo), r_hi - 1) - r_lo
        c = min(max(int(np.rint(col)), c_lo), c_hi - 1) - c_lo
        blocker = nearest[reach_px - 1, r, c]
        t = p0 * m[2, 0] + p1 * m[2, 1] + p2 * m[2, 2] + m[2, 3]
        limit = t - bias
        if not (np.isfinite(blocker) and blocker < limit):
            continue
        radius = max(np.float64(t - blocker) * tan_radius, 0.5 * texel) / texel  # texels
        reach = int(np.floor(radius)) + 1
        if reach <= reach_px:
            if nearest[reach - 1, r, c] >= limit:
                continue
            if farthest[reach - 1, r, c] < limit:
                out[i] = 0.0
                continue
        rel_row, rel_col = np.float64(row) - r_lo, np.float64(col) - c_lo
        hits = 0
        for k in range(len(offsets)):
            rr = int(np.rint(rel_row + radius * offsets[k, 1]))
            cc = int(np.rint(rel_col + radius * offsets[k, 0]))
            # no branch on where a ray lands (which varies from ray to ray): faster
            valid = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
            hits += valid & (flat[rr * w + cc if valid else 0] < limit)
        out[i] = 1.0 - hits / len(offsets)


@dataclass
class Receivers:
    """Fixed shadow receivers (a background's points) grouped in square image tiles, so that
    a frame tests only the tiles its shadow map can reach.

    Attributes
    ----------
    pixels
        (N,) flat image indices of the receivers, tile by tile.
    points
        (N, 3) float32 their camera-frame points (m).
    starts
        (T + 1,) int64: tile ``t``'s receivers are ``starts[t]:starts[t + 1]``.
    corners
        (T, 8, 3) float32 corners of each tile's camera-frame bounding box.
    """

    pixels: np.ndarray
    points: np.ndarray
    starts: np.ndarray
    corners: np.ndarray


def tile_receivers(pixels: np.ndarray, points: np.ndarray, shape: tuple[int, int],
                   tile: int = 16) -> Receivers:
    """Group receivers at flat image indices ``pixels`` (N,) of an image of ``shape`` (H, W),
    camera-frame ``points`` (N, 3), into ``tile`` x ``tile`` px tiles."""
    h, w = shape
    th, tw = -(-h // tile), -(-w // tile)
    grid = np.full((th * tile, tw * tile, 3), np.nan, np.float32)
    rows, cols = np.divmod(pixels, w)
    grid[rows, cols] = points
    blocks = grid.reshape(th, tile, tw, tile, 3)
    seen = ~np.isnan(blocks[..., 0]).all(axis=(1, 3))
    lo = np.where(np.isnan(blocks), np.inf, blocks).min(axis=(1, 3))[seen]
    hi = np.where(np.isnan(blocks), -np.inf, blocks).max(axis=(1, 3))[seen]
    number = np.full(th * tw, -1, np.int32)
    number[np.flatnonzero(seen.ravel())] = np.arange(int(seen.sum()), dtype=np.int32)
    tiles = number[(rows // tile) * tw + cols // tile]
    order = np.argsort(tiles, kind="stable")
    starts = np.searchsorted(tiles[order], np.arange(len(lo) + 1))
    corners = np.stack([np.stack([(hi if i & 4 else lo)[:, 0], (hi if i & 2 else lo)[:, 1],
                                  (hi if i & 1 else lo)[:, 2]], axis=1) for i in range(8)],
                       axis=1)
    return Receivers(np.asarray(pixels)[order], np.asarray(points, np.float32)[order], starts,
                     corners)


def receiver_shadow(receivers: Receivers, shadow: ShadowMap, radius_rad: float,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The receivers that can be shadowed (indices) and their :func:`visibility` (float32),
    the same values as testing every point, computed only on the tiles whose bounding box (its
    corners bound where its points fall, the light transform being affine) covers a texel
    with an object within the largest penumbra; the others see the whole sun."""
    found = blockers(shadow, radius_rad)
    if found is None or len(receivers.points) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    reach_px = found.window[4]
    near = cv2.dilate((shadow.depth > 0).astype(np.uint8),
                      np.ones((2 * reach_px + 1,) * 2, np.uint8))
    counts = cv2.integral(near)  # (H + 1, W + 1) sums of the texels above and left
    row, col = light_texels(receivers.corners.reshape(-1, 3), shadow)
    chosen = _tile_runs(row.reshape(-1, 8), col.reshape(-1, 8), counts, receivers.starts)
    return chosen, visibility(receivers.points, shadow, radius_rad, index=chosen)


@numba.njit(cache=True)
def _tile_runs(row, col, counts, starts):
    """The receivers (indices, tile by tile) of the tiles that the texels with an object near
    reach: a tile's texels are those its box's corners fall in (at ``row``, ``col`` (T, 8)
    float32), a texel of margin for float rounding; ``counts`` (H + 1, W + 1) the integral
    image of the texels with an object near, ``starts`` (T + 1,) the tiles' runs."""
    h, w = counts.shape[0] - 1, counts.shape[1] - 1
    chosen = np.empty(starts[-1], np.int64)
    count = 0
    for t in range(len(row)):
        r0 = int(min(max(np.floor(row[t].min()) - 1, 0), h))
        r1 = int(min(max(np.ceil(row[t].max()) + 2, 0), h))
        c0 = int(min(max(np.floor(col[t].min()) - 1, 0), w))
        c1 = int(min(max(np.ceil(col[t].max()) + 2, 0), w))
        if counts[r1, c1] - counts[r0, c1] - counts[r1, c0] + counts[r0, c0] > 0:
            for i in range(starts[t], starts[t + 1]):
                chosen[count] = i
                count += 1
    return chosen[:count]

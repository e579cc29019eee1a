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

from dataclasses import dataclass

import cv2
import numpy as np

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
    """

    depth: np.ndarray
    transform: np.ndarray
    half: np.ndarray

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


def visibility(points: np.ndarray, shadow: ShadowMap, radius_rad: float,
               bias: float | None = None) -> np.ndarray:
    """Fraction (N,) float32 in [0, 1] of the sun's disk that camera-frame ``points`` (N, 3) see.

    ``radius_rad``: the sun's angular radius (0 = hard shadows). Each point's value depends
    on that point and the map only.

    Rays are sampled only where they can disagree: a receiver's rays land in the window of
    ``floor(radius) + 1`` texels around its texel, so no blocker nearer than the receiver in
    that window (the nearest blocker, an erosion of the map) means every ray is unblocked, and
    only such blockers there (the farthest, a dilation, empty outside the map) means every ray
    is blocked: the values the rays give, without sampling them.
    """
    out = np.ones(len(points), np.float32)
    window = shadow_window(shadow, radius_rad)
    if len(points) == 0 or window is None:
        return out
    r_lo, r_hi, c_lo, c_hi, reach_px = window
    row, col = light_texels(points, shadow)
    texel = shadow.texel
    bias = 2.0 * texel + 0.003 if bias is None else bias
    # work on the part of the map the objects cover, grown by the largest penumbra
    inside = (row >= r_lo - 0.5) & (row < r_hi - 0.5) & (col >= c_lo - 0.5) & (col < c_hi - 0.5)
    index = np.flatnonzero(inside)
    if len(index) == 0:
        return out
    row, col = row[index], col[index]
    crop = shadow.depth[r_lo:r_hi, c_lo:c_hi]
    h, w = crop.shape
    texels = ((np.round(row).clip(r_lo, r_hi - 1).astype(np.int32) - r_lo) * w
              + np.round(col).clip(c_lo, c_hi - 1).astype(np.int32) - c_lo)
    occupied = np.where(crop > 0, crop, np.inf).astype(np.float32)
    kernel = np.ones((2 * reach_px + 1,) * 2, np.uint8)
    # nearest blocker within the largest penumbra (in texels) around each receiver
    blocker = cv2.erode(occupied, kernel).ravel()[texels]
    p = np.asarray(points, np.float32)[index]
    m = shadow.transform.astype(np.float32)
    t = p[:, 0] * m[2, 0] + p[:, 1] * m[2, 1] + p[:, 2] * m[2, 2] + m[2, 3]
    candidate = np.flatnonzero(np.isfinite(blocker) & (blocker < t - bias))
    if len(candidate) == 0:
        return out
    index, t, blocker, texels = index[candidate], t[candidate], blocker[candidate], texels[
        candidate]
    row, col = row[candidate] - r_lo, col[candidate] - c_lo
    radius = np.maximum((t - blocker) * np.tan(radius_rad), 0.5 * texel) / texel  # texels
    # every ray lands within reach = floor(radius) + 1 texels of the receiver's texel: where
    # the window of that reach holds no blocker nearer than the receiver, or only such
    # blockers, every ray gives the same answer
    reach = np.floor(radius).astype(np.int64) + 1
    decided = np.zeros(len(index), bool)
    for k in range(1, reach_px + 1):
        chosen = np.flatnonzero(reach == k)
        if len(chosen) == 0:
            continue
        window = np.ones((2 * k + 1,) * 2, np.uint8)
        near = cv2.erode(occupied, window).ravel()[texels[chosen]]
        far = cv2.dilate(occupied, window, borderType=cv2.BORDER_CONSTANT,
                         borderValue=float("inf")).ravel()[texels[chosen]]
        limit = t[chosen] - bias
        lit, umbra = near >= limit, far < limit
        out[index[chosen[umbra]]] = 0.0
        decided[chosen[lit | umbra]] = True
    sampled = np.flatnonzero(~decided)
    if len(sampled) == 0:
        return out
    index, t, row, col, radius = (index[sampled], t[sampled], row[sampled], col[sampled],
                                  radius[sampled])
    offsets = disk_pattern()
    rr = np.round(row[:, None] + radius[:, None] * offsets[None, :, 1]).astype(np.int32)
    cc = np.round(col[:, None] + radius[:, None] * offsets[None, :, 0]).astype(np.int32)
    valid = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    first = occupied.ravel()[np.where(valid, rr * w + cc, 0)]
    blocked = valid & (first < t[:, None] - bias)
    out[index] = 1.0 - blocked.mean(axis=1)
    return out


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
    tiles
        (N,) int32 the tile of each receiver.
    corners
        (T, 8, 3) float32 corners of each tile's camera-frame bounding box.
    """

    pixels: np.ndarray
    points: np.ndarray
    tiles: np.ndarray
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
    corners = np.stack([np.stack([(hi if i & 4 else lo)[:, 0], (hi if i & 2 else lo)[:, 1],
                                  (hi if i & 1 else lo)[:, 2]], axis=1) for i in range(8)],
                       axis=1)
    return Receivers(pixels, np.asarray(points, np.float32), tiles, corners)


def receiver_shadow(receivers: Receivers, shadow: ShadowMap, radius_rad: float,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The receivers that can be shadowed (indices) and their :func:`visibility` (float32),
    the same values as testing every point, computed only on the tiles whose bounding box (its
    corners bound where its points fall, the light transform being affine) covers a texel
    with an object within the largest penumbra; the others see the whole sun."""
    window = shadow_window(shadow, radius_rad)
    if window is None or len(receivers.points) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    reach_px = window[4]
    near = cv2.dilate((shadow.depth > 0).astype(np.uint8),
                      np.ones((2 * reach_px + 1,) * 2, np.uint8))
    counts = cv2.integral(near)  # (H + 1, W + 1) sums of the texels above and left
    h, w = near.shape
    row, col = light_texels(receivers.corners.reshape(-1, 3), shadow)
    row, col = row.reshape(-1, 8), col.reshape(-1, 8)
    # texels a receiver of the tile can round to, a texel of margin for float rounding
    r0 = np.clip(np.floor(row.min(axis=1)) - 1, 0, h).astype(np.int64)
    r1 = np.clip(np.ceil(row.max(axis=1)) + 2, 0, h).astype(np.int64)
    c0 = np.clip(np.floor(col.min(axis=1)) - 1, 0, w).astype(np.int64)
    c1 = np.clip(np.ceil(col.max(axis=1)) + 2, 0, w).astype(np.int64)
    blocked = counts[r1, c1] - counts[r0, c1] - counts[r1, c0] + counts[r0, c0]
    chosen = np.flatnonzero((blocked > 0)[receivers.tiles])
    return chosen, visibility(receivers.points[chosen], shadow, radius_rad)

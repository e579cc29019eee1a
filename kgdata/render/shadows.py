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
    h, w = renderer.height, renderer.width
    half = np.array([reach * max(1.0, w / h), reach * max(1.0, h / w)])
    depth = renderer.render_light_depth(transform, half[0], half[1], 0.01, 2 * reach + 0.1)
    return ShadowMap(depth, transform, half)


def visibility(points: np.ndarray, shadow: ShadowMap, radius_rad: float,
               bias: float | None = None) -> np.ndarray:
    """Fraction (N,) float32 in [0, 1] of the sun's disk that camera-frame ``points`` (N, 3) see.

    ``radius_rad``: the sun's angular radius (0 = hard shadows).
    """
    out = np.ones(len(points), np.float32)
    if len(points) == 0 or not (shadow.depth > 0).any():
        return out
    h, w = shadow.depth.shape
    # column by column: an (N, 3) @ (3, 3) matmul goes through BLAS, slow here for large N
    p = np.asarray(points, np.float32)
    m = shadow.transform.astype(np.float32)
    local = np.stack([p[:, 0] * m[i, 0] + p[:, 1] * m[i, 1] + p[:, 2] * m[i, 2] + m[i, 3]
                      for i in range(3)], axis=1)
    col = (local[:, 0] + np.float32(shadow.half[0])) * np.float32(w / (2 * shadow.half[0])) - 0.5
    row = (local[:, 1] + np.float32(shadow.half[1])) * np.float32(h / (2 * shadow.half[1])) - 0.5
    texel = shadow.texel
    bias = 2.0 * texel + 0.003 if bias is None else bias
    reach_px = int(np.clip(np.ceil(0.5 * np.tan(radius_rad) / texel), 1, 24))
    # work on the part of the map the objects cover, grown by the largest penumbra
    rows = np.flatnonzero((shadow.depth > 0).any(axis=1))
    cols = np.flatnonzero((shadow.depth > 0).any(axis=0))
    r_lo, r_hi = max(rows[0] - reach_px, 0), min(rows[-1] + reach_px + 1, h)
    c_lo, c_hi = max(cols[0] - reach_px, 0), min(cols[-1] + reach_px + 1, w)
    inside = (row >= r_lo - 0.5) & (row < r_hi - 0.5) & (col >= c_lo - 0.5) & (col < c_hi - 0.5)
    index = np.flatnonzero(inside)
    if len(index) == 0:
        return out
    r0 = np.zeros(len(points), np.int64)
    c0 = np.zeros(len(points), np.int64)
    r0[index] = np.round(row[index]).clip(r_lo, r_hi - 1)
    c0[index] = np.round(col[index]).clip(c_lo, c_hi - 1)
    crop = shadow.depth[r_lo:r_hi, c_lo:c_hi]
    occupied = np.where(crop > 0, crop, np.inf).astype(np.float32)
    # nearest blocker within the largest penumbra (in texels) around each receiver
    nearest = cv2.erode(occupied, np.ones((2 * reach_px + 1,) * 2, np.uint8))
    row, col = row - r_lo, col - c_lo
    h, w = occupied.shape
    blocker = nearest[r0[index] - r_lo, c0[index] - c_lo]
    t = local[index, 2]
    candidate = np.isfinite(blocker) & (blocker < t - bias)
    index, t, blocker = index[candidate], t[candidate], blocker[candidate]
    if len(index) == 0:
        return out
    radius = np.maximum((t - blocker) * np.tan(radius_rad), 0.5 * texel) / texel  # texels
    offsets = disk_pattern()
    rr = np.round(row[index, None] + radius[:, None] * offsets[None, :, 1]).astype(int)
    cc = np.round(col[index, None] + radius[:, None] * offsets[None, :, 0]).astype(int)
    valid = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    first = occupied[rr.clip(0, h - 1), cc.clip(0, w - 1)]
    blocked = valid & (first < t[:, None] - bias)
    out[index] = 1.0 - blocked.mean(axis=1)
    return out

"""Compositing rendered objects over a real background, and the exact NOCS map."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from kgdata.color import to_display, to_linear
from kgdata.compiled import listen
from kgdata.io.nocs import mask_bbox
from kgdata.render.camera import Intrinsics, pixel_rays

listen()  # count this process's compilations of the kernels below

#: :func:`~kgdata.color.to_linear` of each 8-bit level (level / 255 in float32), looked up
#: instead of computed per pixel: the same float32 values.
_LINEAR_OF_LEVEL = to_linear(np.arange(256, dtype=np.uint8) / np.float32(255.0))


@dataclass
class Composite:
    """One composited frame.

    Attributes
    ----------
    color
        (H, W, 3) uint8 RGB.
    composed_depth
        (H, W) float32 metres: per pixel the nearer of object and background, 0 = none.
    object_depth
        (H, W) float32 metres: object depth where an object is visible, else 0.
    ids
        (H, W) uint8 object index + 1 where an object is visible, 0 elsewhere.
    """

    color: np.ndarray
    composed_depth: np.ndarray
    object_depth: np.ndarray
    ids: np.ndarray


def visible_ids(ids: np.ndarray, depth: np.ndarray, background_depth: np.ndarray) -> np.ndarray:
    """Object index + 1 where the object wins the depth test against the background.

    ids, depth: (H, W) from the instance pass; background_depth: (H, W) metres, 0 = none
    (an object in front of missing background depth is visible). Returns (H, W) uint8.
    """
    wins = (ids > 0) & ((background_depth <= 0) | (depth < background_depth))
    return np.where(wins, ids, 0).astype(np.uint8)


def composite(background_color: np.ndarray, background_depth: np.ndarray,
              shaded: np.ndarray, alpha: np.ndarray, ids: np.ndarray,
              depth: np.ndarray, edge_ids: np.ndarray | None = None,
              edge_depth: np.ndarray | None = None) -> Composite:
    """Composite the rendered objects over the background.

    Parameters
    ----------
    background_color
        (H, W, 3) uint8 RGB; background_depth: (H, W) float32 metres, 0 = none.
    shaded
        (H, W, 3) float32 object colour in [0, 1]; alpha: (H, W) uint8 silhouette coverage.
    ids, depth
        (H, W) instance pass: object index + 1 and depth in metres (the labels).
    edge_ids, edge_depth
        The same, extended onto the partly covered pixels just outside the instance pass
        (:func:`kgdata.render.shading.coverage_fill`), or ``None`` (no anti-aliasing outside).

    Where an object is shown (it wins the depth test at the pixel, or covers part of a pixel
    next to it and is nearer than the background there) the colour is ``alpha·shaded + (1 −
    alpha)·background`` (anti-aliased silhouettes); elsewhere it is the background. Labels
    (ids, depths) come from ``ids``/``depth`` only.
    """
    shown = visible_ids(ids, depth, background_depth)
    wins = shown > 0
    drawn = wins
    if edge_ids is not None and edge_depth is not None:
        drawn = wins | ((ids == 0) & (visible_ids(edge_ids, edge_depth, background_depth) > 0)
                        & (alpha > 0))
    color = background_color.copy()
    # contiguous whatever the caller passes (the normal pass's alpha is a strided view): one
    # compiled signature
    _blend(np.ascontiguousarray(shaded, np.float32), np.ascontiguousarray(alpha, np.uint8),
           drawn, color)
    object_depth = np.where(wins, depth, 0.0).astype(np.float32)
    composed = np.where(wins, depth, background_depth).astype(np.float32)
    return Composite(color, composed, object_depth, shown)


@numba.njit(cache=True)
def _blend(shaded, alpha, drawn, color):
    """:func:`composite`'s colour at the ``drawn`` pixels, in place over the background
    ``color``: ``round(a·shaded·255 + (1 − a)·color)``, ``a = alpha / 255``, in float32 and in
    this order, rounded half to even and clipped to [0, 255]."""
    height, width = drawn.shape
    for y in range(height):
        for x in range(width):
            if not drawn[y, x]:
                continue
            a = np.float32(alpha[y, x]) / np.float32(255.0)
            for c in range(3):
                value = (a * shaded[y, x, c] * np.float32(255.0)
                         + (np.float32(1.0) - a) * np.float32(color[y, x, c]))
                color[y, x, c] = np.uint8(min(max(np.rint(value), np.float32(0.0)),
                                              np.float32(255.0)))


def darkened(color: np.ndarray, box: tuple[int, int, int, int], kept: np.ndarray,
             below: float) -> np.ndarray:
    """``color`` (H, W, 3) uint8 with the pixels of ``box`` (y0, x0, y1, x1) that keep less
    than ``below`` of their irradiance (``kept``, (y1 − y0, x1 − x0) float32 shares) scaled by
    their share in linear light: a copy, or ``color`` itself when no pixel is below."""
    dark = kept < below
    count = int(np.count_nonzero(dark))
    if count == 0:
        return color
    color = np.ascontiguousarray(color, np.uint8)  # one compiled signature
    linear = np.empty((count, 3), np.float32)
    _gather_kept(color, box[0], box[1], dark, kept, _LINEAR_OF_LEVEL, linear)
    out = color.copy()
    _store_display(to_display(linear), box[0], box[1], dark, out)
    return out


@numba.njit(cache=True)
def _gather_kept(color, y0, x0, dark, kept, linear_of_level, linear):
    """:func:`darkened`'s ``linear`` (N, 3): each ``dark`` pixel's linear colour times its
    share (floored at 0), in row-major order."""
    n = 0
    for y in range(dark.shape[0]):
        for x in range(dark.shape[1]):
            if dark[y, x]:
                share = max(kept[y, x], np.float32(0.0))
                for c in range(3):
                    linear[n, c] = linear_of_level[color[y0 + y, x0 + x, c]] * share
                n += 1


@numba.njit(cache=True)
def _store_display(display, y0, x0, dark, out):
    """Writes :func:`darkened`'s display values (N, 3) in [0, 1], rounded half to even to
    8 bits and clipped, back to the ``dark`` pixels of ``out`` in row-major order."""
    n = 0
    for y in range(dark.shape[0]):
        for x in range(dark.shape[1]):
            if dark[y, x]:
                for c in range(3):
                    value = np.rint(display[n, c] * np.float32(255.0))
                    out[y0 + y, x0 + x, c] = np.uint8(min(max(value, np.float32(0.0)),
                                                          np.float32(255.0)))
                n += 1


def nocs_map(ids: np.ndarray, depth: np.ndarray, poses: list[np.ndarray | None],
             intrinsics: Intrinsics) -> np.ndarray:
    """Canonical (NOCS) coordinates of the visible surface: (H, W, 3) float32, 0 elsewhere.

    Parameters
    ----------
    ids, depth
        (H, W) visible object index + 1 and depth (m) at pixel centres.
    poses
        Per object the NOCS pose sRT (object NOCS frame -> camera), ``None`` when hidden.

    The coordinate of a pixel is ``sRT⁻¹ · backproject(depth)``: exactly what a flat,
    unlit render with vertex colours = NOCS coordinates shows at the pixel centre.
    """
    coords = np.zeros(depth.shape + (3,), np.float32)
    if not (ids > 0).any():
        return coords
    inverses = np.stack([np.eye(4) if p is None else np.linalg.inv(p) for p in poses])
    _canonical_points(np.ascontiguousarray(ids, np.uint8), np.ascontiguousarray(depth, np.float32),
                      pixel_rays(intrinsics), inverses.astype(np.float32),
                      tuple(mask_bbox(ids > 0)), coords)
    return coords


@numba.njit(cache=True)
def _canonical_points(ids, depth, rays, inverses, box, out):
    """:func:`nocs_map`'s loop over the pixels of ``box`` (y0, x0, y1, x1): ``out`` = the
    float32 ``R·(depth·ray) + t`` of each object pixel's ``inverses[id − 1]`` (K, 4, 4), the
    products summed in axis order (as numpy's float32 einsum sums them)."""
    for y in range(box[0], box[2]):
        for x in range(box[1], box[3]):
            index = ids[y, x]
            if index == 0:
                continue
            m, d = inverses[index - 1], depth[y, x]
            px, py, pz = rays[y, x, 0] * d, rays[y, x, 1] * d, rays[y, x, 2] * d
            for c in range(3):
                out[y, x, c] = m[c, 0] * px + m[c, 1] * py + m[c, 2] * pz + m[c, 3]

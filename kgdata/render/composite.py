"""Compositing rendered objects over a real background, and the exact NOCS map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kgdata.io.nocs import mask_bbox
from kgdata.render.camera import Intrinsics, pixel_rays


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
    a = alpha[drawn].astype(np.float32)[:, None] / 255.0
    blended = a * shaded[drawn] * 255.0 + (1.0 - a) * background_color[drawn]
    color[drawn] = np.clip(np.round(blended), 0, 255).astype(np.uint8)
    object_depth = np.where(wins, depth, 0.0).astype(np.float32)
    composed = np.where(wins, depth, background_depth).astype(np.float32)
    return Composite(color, composed, object_depth, shown)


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
    y0, x0, y1, x1 = mask_bbox(ids > 0)
    box = (slice(y0, y1), slice(x0, x1))  # the objects' box
    ids, depth = ids[box], depth[box]
    where = ids > 0
    inverses = np.stack([np.eye(4) if p is None else np.linalg.inv(p) for p in poses])
    inverse = inverses[ids[where].astype(np.int64) - 1].astype(np.float32)
    points = pixel_rays(intrinsics)[box][where] * depth[where][:, None]
    coords[box][where] = (np.einsum("nij,nj->ni", inverse[:, :3, :3], points)
                          + inverse[:, :3, 3])
    return coords

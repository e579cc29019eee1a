"""The per-scene contact sheet: every frame with projected 3D boxes and axes, beside its mask
and NOCS map (to look at)."""

from __future__ import annotations

import cv2
import numpy as np

from kgdata.geometry import transform_points
from kgdata.io.nocs import NocsInstance
from kgdata.render.camera import Intrinsics, project

#: Box edges as corner-index pairs, corners ordered x-major then y then z (0/1 = min/max).
_EDGES = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5),
          (2, 6), (3, 7))
_CLASS_COLORS = ((160, 160, 160), (255, 200, 0), (0, 200, 255), (255, 80, 200), (120, 255, 80),
                 (255, 120, 40), (80, 120, 255))


def box_corners(size: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a box of extents ``size`` (3,) centred at 0 (x-major order)."""
    half = np.asarray(size) / 2.0
    return np.array([[x, y, z] for x in (-half[0], half[0]) for y in (-half[1], half[1])
                     for z in (-half[2], half[2])])


def annotate(color: np.ndarray, instances: list[NocsInstance],
             intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) uint8 RGB copy of ``color`` with each instance's sRT box, axes and name."""
    image = color.copy()
    for inst in instances:
        corners = transform_points(inst.sRT, box_corners(inst.size))
        if (corners[:, 2] <= 0).any():
            continue
        uv = np.round(project(corners, intrinsics)).astype(int)
        shade = _CLASS_COLORS[inst.class_id % len(_CLASS_COLORS)]
        for a, b in _EDGES:
            cv2.line(image, tuple(uv[a]), tuple(uv[b]), shade, 1, cv2.LINE_AA)
        axes = transform_points(inst.sRT, np.vstack([np.zeros(3), np.diag(inst.size) / 2]))
        ends = np.round(project(axes, intrinsics)).astype(int)
        for tip, axis_color in zip(ends[1:], ((255, 0, 0), (0, 255, 0), (0, 0, 255)),
                                   strict=True):
            cv2.line(image, tuple(ends[0]), tuple(tip), axis_color, 2, cv2.LINE_AA)
        label = f"{inst.inst_id}:{inst.category}"
        cv2.putText(image, label, tuple(uv.min(axis=0)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, shade, 1,
                    cv2.LINE_AA)
    return image


def frame_panel(annotated: np.ndarray, mask: np.ndarray, coord: np.ndarray,
                width: int = 240) -> np.ndarray:
    """(h, 3·width, 3) uint8 RGB thumbnails side by side: the annotated colour frame, its mask
    (one colour per instance, black background) and its NOCS map as ``_coord.png`` shows it;
    ``h`` keeps the aspect ratio.

    mask: (H, W) uint8, 255 = background; coord: (H, W, 3) uint8 B, G, R of ``_coord.png``
    as cv2 reads and :func:`kgdata.io.nocs.encode_coord` makes it, black outside the objects.
    The panel depends only on what a frame's files hold, so it can be rebuilt from them.
    """
    size = (width, round(mask.shape[0] * width / mask.shape[1]))
    small_mask = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
    small_coord = cv2.resize(coord, size, interpolation=cv2.INTER_NEAREST)[..., ::-1]
    palette = np.array(_CLASS_COLORS * 40, np.uint8)[:256]
    outside = (small_mask == 255)[..., None]
    mask_rgb = np.where(outside, 0, palette[small_mask]).astype(np.uint8)
    nocs_rgb = np.where(outside, 0, small_coord).astype(np.uint8)
    colour = cv2.resize(annotated, size, interpolation=cv2.INTER_AREA)
    return np.hstack([colour, mask_rgb, nocs_rgb])


def contact_sheet(images: list[np.ndarray], titles: list[str], columns: int = 5,
                  thumb_width: int = 320) -> np.ndarray:
    """Tile (H, W, 3) RGB images into one (rows·h, columns·w, 3) uint8 RGB sheet."""
    h, w = images[0].shape[:2]
    thumb = (thumb_width, round(h * thumb_width / w))
    tiles = []
    for image, title in zip(images, titles, strict=True):
        tile = cv2.resize(image, thumb, interpolation=cv2.INTER_AREA)
        cv2.putText(tile, title, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                    cv2.LINE_AA)
        tiles.append(tile)
    columns = min(columns, len(tiles))
    rows = -(-len(tiles) // columns)
    sheet = np.zeros((rows * thumb[1], columns * thumb[0], 3), np.uint8)
    for index, tile in enumerate(tiles):
        r, c = divmod(index, columns)
        sheet[r * thumb[1] : (r + 1) * thumb[1], c * thumb[0] : (c + 1) * thumb[0]] = tile
    return sheet

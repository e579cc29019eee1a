"""Per-instance training samples from a NOCS frame, computed as SPD's ``PoseDataset`` does.

What one sample is (SPD ``data/pose_dataset.py`` ``__getitem__`` and ``lib/utils.get_bbox``,
generalised from 640x480 to any image size):

1. **Crop window** (:func:`crop_window`): from the mask bbox ``[y1, x1, y2, x2]`` (y2, x2
   exclusive), side ``w = (max(y2 - y1, x2 - x1) // step + 1) * step``, at most ``max_window``
   and the image's shorter side; ``half = w // 2``; centre ``((y1 + y2) // 2, (x1 + x2) // 2)``;
   window ``[cy - half, cy + half) x [cx - half, cx + half)`` shifted back inside the image
   where it sticks out. The window is square with side ``2 * half``.
2. **Valid pixels**: instance mask and depth > 0, inside the window, in row-major order of the
   window (``mask[rmin:rmax, cmin:cmax].flatten().nonzero()``).
3. **Point subset** (:func:`select_points`): more than ``P`` valid pixels -> ``P`` of them drawn
   without replacement with the sample's generator and kept in ascending order (SPD's shuffled
   0/1 mask has the same distribution); fewer -> all of them repeated in order (``np.pad`` wrap).
4. **Observed points** (:func:`back_project`): ``z = depth_mm / 1000``, ``x = (col - cx) z / fx``,
   ``y = (row - cy) z / fy``: (P, 3) float32 metres, OpenCV camera frame.
5. **NOCS**: the coord map at those pixels (``value - 0.5``), (P, 3) float32, unmodified (SPD's
   mug re-centring and the symmetric-rotation canonicalisation are the trainer's business).
6. **Colour crop**: ``rgb[rmin:rmax, cmin:cmax]`` resized to ``S x S`` with
   ``cv2.INTER_LINEAR``, (S, S, 3) uint8 RGB (no normalisation).
7. **choose** (:func:`resize_choose`): window-local index ``k`` -> ``floor(k // w * S / w) * S +
   floor(k % w * S / w)``, the pixel of the resized crop, (P,) int32.
"""

from __future__ import annotations

import cv2
import numpy as np

from kgdata.geometry import backproject_pixels
from kgdata.io.nocs import BACKGROUND_ID
from kgdata.mesh.sample import farthest_point_indices


def crop_window(bbox: list[int] | np.ndarray, height: int, width: int, step: int = 40,
                max_window: int = 440) -> tuple[int, int, int, int]:
    """SPD's square crop window around a mask bbox.

    Parameters
    ----------
    bbox
        ``[y1, x1, y2, x2]`` of the mask, y2 and x2 exclusive.
    height, width
        Image size (px).
    step, max_window
        Rounding step and largest side of the window (px).

    Returns
    -------
    ``(rmin, rmax, cmin, cmax)``, rmax and cmax exclusive, ``rmax - rmin == cmax - cmin``.
    """
    y1, x1, y2, x2 = (int(v) for v in bbox)
    size = min((max(y2 - y1, x2 - x1) // step + 1) * step, max_window, height, width)
    half = size // 2
    rmin, cmin = (y1 + y2) // 2 - half, (x1 + x2) // 2 - half
    rmin = min(max(rmin, 0), height - 2 * half)
    cmin = min(max(cmin, 0), width - 2 * half)
    return rmin, rmin + 2 * half, cmin, cmin + 2 * half


def valid_window_indices(mask: np.ndarray, depth: np.ndarray, inst_id: int,
                         window: tuple[int, int, int, int]) -> np.ndarray:
    """Row-major indices, inside the window, of the pixels of ``inst_id`` with depth.

    mask: (H, W) uint8 instance ids; depth: (H, W) uint16 mm. Returns (K,) int64.
    """
    rmin, rmax, cmin, cmax = window
    valid = (mask[rmin:rmax, cmin:cmax] == inst_id) & (depth[rmin:rmax, cmin:cmax] > 0)
    return np.flatnonzero(valid)


def select_points(indices: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` of ``indices`` (K,), K > 0: a sorted random subset, or all repeated in order."""
    if len(indices) > count:
        return indices[np.sort(rng.choice(len(indices), count, replace=False))]
    return np.pad(indices, (0, count - len(indices)), mode="wrap")


def resize_choose(indices: np.ndarray, window_size: int, crop: int) -> np.ndarray:
    """Window-local row-major indices (P,) of a ``window_size`` square -> indices into the
    ``crop x crop`` resized crop, SPD's ``floor(row * ratio) * crop + floor(col * ratio)``:
    (P,) int32."""
    ratio = crop / window_size
    rows, cols = np.divmod(indices, window_size)
    return (np.floor(rows * ratio) * crop + np.floor(cols * ratio)).astype(np.int32)


def back_project(rows: np.ndarray, cols: np.ndarray, depth_mm: np.ndarray,
                 intrinsics: tuple[float, float, float, float]) -> np.ndarray:
    """Pixels (P,) and their depth (P,) uint16 mm -> (P, 3) float32 camera-frame points (m).

    intrinsics: ``(fx, fy, cx, cy)``.
    """
    fx, fy, cx, cy = intrinsics
    z = depth_mm.astype(np.float64) / 1000.0
    return backproject_pixels(rows, cols, z, fx, fy, cx, cy).astype(np.float32)


def crop_color(color: np.ndarray, window: tuple[int, int, int, int], crop: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> the window resized to (crop, crop, 3) uint8 (bilinear)."""
    rmin, rmax, cmin, cmax = window
    return cv2.resize(color[rmin:rmax, cmin:cmax], (crop, crop), interpolation=cv2.INTER_LINEAR)


def observed_sample(color: np.ndarray, depth: np.ndarray, mask: np.ndarray, coord: np.ndarray,
                    inst_id: int, bbox: list[int], intrinsics: tuple[float, float, float, float],
                    rng: np.random.Generator, crop: int = 192, points: int = 1024,
                    min_points: int = 1, window_step: int = 40,
                    max_window: int = 440) -> dict[str, np.ndarray] | None:
    """The image-derived arrays of one instance (steps 1-7 of the module docstring).

    Parameters
    ----------
    color, depth, mask, coord
        (H, W, 3) uint8 RGB; (H, W) uint16 mm; (H, W) uint8 ids (255 background);
        (H, W, 3) float32 canonical coordinates.
    inst_id, bbox
        The instance's id in ``mask`` and its mask bbox ``[y1, x1, y2, x2]``.

    Returns
    -------
    ``None`` when fewer than ``min_points`` valid pixels lie in the window, else
    ``rgb`` (crop, crop, 3) uint8, ``choose`` (P,) int32, ``pixels`` (P, 2) uint16 (row, col in
    the frame), ``points`` (P, 3) float32 m, ``nocs`` (P, 3) float32, ``window`` (4,) int32
    ``[rmin, rmax, cmin, cmax]``.
    """
    if inst_id == BACKGROUND_ID:
        raise ValueError("255 is the background id, not an instance")
    height, width = mask.shape
    window = crop_window(bbox, height, width, window_step, max_window)
    valid = valid_window_indices(mask, depth, inst_id, window)
    if len(valid) < max(min_points, 1):
        return None
    chosen = select_points(valid, points, rng)
    side = window[1] - window[0]
    rows, cols = np.divmod(chosen, side)
    rows, cols = rows + window[0], cols + window[2]
    return {"rgb": crop_color(color, window, crop),
            "choose": resize_choose(chosen, side, crop),
            "pixels": np.column_stack([rows, cols]).astype(np.uint16),
            "points": back_project(rows, cols, depth[rows, cols], intrinsics),
            "nocs": coord[rows, cols].astype(np.float32),
            "window": np.asarray(window, np.int32)}


def point_graspness(graspness_map: np.ndarray | None, pixels: np.ndarray) -> np.ndarray:
    """Graspness (P,) float32 of the chosen pixels (P, 2) from an (H, W) map; NaN without one
    (and where the map has no observed point)."""
    if graspness_map is None:
        return np.full(len(pixels), np.nan, np.float32)
    return graspness_map[pixels[:, 0], pixels[:, 1]].astype(np.float32)


def point_graspable(graspable_map: np.ndarray | None, pixels: np.ndarray) -> np.ndarray:
    """The frame's graspable label (P,) bool of the chosen pixels (P, 2) from its (H, W)
    ``graspable_map``; false without one."""
    if graspable_map is None:
        return np.zeros(len(pixels), bool)
    return graspable_map[pixels[:, 0], pixels[:, 1]].astype(bool)


def model_subset(points: np.ndarray, count: int) -> np.ndarray:
    """A farthest point subset of a model's (N, >=3) points, in file order: (count, 3) float32
    NOCS coordinates (N >= count; all N when count >= N)."""
    xyz = np.asarray(points[:, :3], np.float32)
    return xyz[np.sort(farthest_point_indices(xyz, count))]

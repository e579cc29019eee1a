"""Kinect-like depth noise for the rendered objects.

Model (structured-light sensor, after Nguyen, Izadi and Lovell 2012 and Khoshelham and Elberink
2012): axial Gaussian noise with sigma(z) = 0.0012 + 0.0019 (z − 0.4)² m; disparity
quantisation to 1/8 pixel for a 7.5 cm baseline at the frame's focal length; and holes at
depth edges, where a pixel on a discontinuity of more than ``edge_jump_m`` is dropped with
probability ``edge_drop``. Background pixels keep their real sensor depth.
"""

from __future__ import annotations

import cv2
import numpy as np

BASELINE_M = 0.075
SUBPIXEL = 8.0


def kinect_noise(depth: np.ndarray, region: np.ndarray, focal: float, rng: np.random.Generator,
                 edge_jump_m: float = 0.02, edge_drop: float = 0.5) -> np.ndarray:
    """Noisy copy of ``depth`` inside ``region``.

    Parameters
    ----------
    depth
        (H, W) float32 metres, 0 = none (the composed depth).
    region
        (H, W) bool pixels to perturb (the visible objects).
    focal
        Focal length in pixels (fx).

    Returns
    -------
    (H, W) float32 metres, 0 where a hole was made.
    """
    z = depth.astype(np.float64)
    noisy = z.copy()
    target = region & (z > 0)
    zt = z[target]
    zt = zt + rng.normal(0.0, 1.0, zt.shape) * (0.0012 + 0.0019 * (zt - 0.4) ** 2)
    disparity = BASELINE_M * focal / np.maximum(zt, 1e-3)
    zt = BASELINE_M * focal / np.maximum(np.round(disparity * SUBPIXEL) / SUBPIXEL, 1e-6)
    noisy[target] = zt
    grown = cv2.dilate(z.astype(np.float32), np.ones((3, 3), np.uint8))
    shrunk = cv2.erode(np.where(z > 0, z, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
    edges = region & ((grown - shrunk) > edge_jump_m)
    drop = edges & (rng.random(z.shape) < edge_drop)
    noisy[drop] = 0.0
    return noisy.astype(np.float32)

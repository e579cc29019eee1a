"""The background camera's look on the inserted objects: gain, defocus, noise, compression.

Rendered pixels are clean; the background's are not. Applied to the object region only (pixels
with coverage, grown by 2 px for the blur and the compression blocks), so the background keeps
its own pixels and labels are untouched:

1. colour gain: a per-channel factor drawn from ``gain``;
2. defocus: Gaussian blur of sigma drawn from ``blur_px`` (the objects' edges soften against
   the background as a lens would blur them);
3. noise: Gaussian noise of the background's own level, measured on the table as the robust
   (MAD) spread of the residual of a 3x3 median filter;
4. compression: a JPEG round trip at a quality drawn from ``jpeg_quality``, kept in the region.
"""

from __future__ import annotations

import cv2
import numpy as np

from kgdata.config import SensorConfig


def noise_level(color: np.ndarray, mask: np.ndarray) -> float:
    """Noise sigma (8-bit levels) of (H, W, 3) uint8 ``color`` on the (H, W) bool ``mask``.

    1.4826 · median |I − median3x3(I)| of the grey image: for i.i.d. Gaussian noise on a
    smooth surface this is close to sigma; texture raises it a little.
    """
    grey = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    residual = grey.astype(np.float32) - cv2.medianBlur(grey, 3).astype(np.float32)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    values = residual[inner] if inner.sum() > 100 else residual.ravel()
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def apply_sensor(color: np.ndarray, region: np.ndarray, config: SensorConfig, noise: float,
                 rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 ``color`` with the sensor look applied inside ``region`` (H, W) bool."""
    if not config.enabled or not region.any():
        return color
    grown = cv2.dilate(region.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    out = color.astype(np.float32)
    gain = rng.uniform(*config.gain, 3).astype(np.float32)
    out[region] *= gain
    sigma = float(rng.uniform(*config.blur_px))
    if sigma > 0.05:
        blurred = cv2.GaussianBlur(out, (0, 0), sigma)
        out[grown] = blurred[grown]
    if config.noise == "measure" and noise > 0:
        out[region] += rng.normal(0.0, noise, (int(region.sum()), 3)).astype(np.float32)
    result = np.clip(np.round(out), 0, 255).astype(np.uint8)
    if config.jpeg_quality is not None:
        quality = int(rng.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(result, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            decoded = cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            result[grown] = decoded[grown]
    return np.where(grown[..., None], result, color)

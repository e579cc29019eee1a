"""The background camera's look on the inserted objects: gain, defocus, noise, compression.

Rendered pixels are clean; the background's are not. Applied to the object region only (pixels
with coverage, grown by 2 px for the blur and the compression blocks), so the background keeps
its own pixels and labels are untouched:

1. colour gain: a per-channel factor drawn from ``gain``;
2. defocus or sharpening, measured (``blur = "measure"``) on the background's edges
   (:func:`blur_level` over the whole frame: the edges of real objects, what the inserts
   stand beside): a background reading softer than the rendered layer gets it a Gaussian blur
   of the difference in quadrature; one reading sharper (in-camera sharpening: most camera
   pipelines unsharp-mask, and their frames read below a pixel-grid step edge) gets it the
   unsharp mask (:func:`sharpening`) that scales a step edge's reading alike; so
   that the same estimator reads the same edges on the inserted objects as on the frame. Or a
   blur drawn from ``blur_px`` (``blur = "draw"``);
3. noise: luminance-heavy, spatially correlated Gaussian noise (:func:`sensor_noise`) scaled
   so that the background's own estimator (:func:`noise_level`, the spread of the residual of
   a 3x3 median filter on the table) reads the same level on it as on the table;
4. compression: a JPEG round trip at a quality drawn from ``jpeg_quality``, kept in the region.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from kgdata.config import SensorConfig

#: Side (px) of the blocks :func:`noise_level` compares.
NOISE_BLOCK_PX = 8
#: Percentile of the blocks' spreads taken as the noise (the flattest blocks).
NOISE_PERCENTILE = 10


def noise_level(color: np.ndarray, mask: np.ndarray) -> float:
    """Noise sigma (8-bit levels) of (H, W, 3) uint8 ``color`` on the (H, W) bool ``mask``.

    The spread of the residual ``r = I − median3x3(I)``, ``sqrt(π/2) · mean |r|`` over
    residuals under 8 levels (a median of absolute values would be stuck on the integer
    levels), per ``NOISE_BLOCK_PX`` block lying inside the mask; the ``NOISE_PERCENTILE``-th
    percentile of the blocks (a block-based estimate: texture such as wood grain raises the
    spread of most blocks, the flattest ones hold the sensor's noise only). With fewer than 10
    such blocks, the spread over all mask pixels.
    """
    grey = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    residual = np.abs(grey.astype(np.float32) - cv2.medianBlur(grey, 3).astype(np.float32))
    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    kept = (residual < 8) & inner
    b = NOISE_BLOCK_PX
    h, w = (grey.shape[0] // b) * b, (grey.shape[1] // b) * b

    def blocks(a: np.ndarray) -> np.ndarray:
        return a[:h, :w].reshape(h // b, b, w // b, b).sum(axis=(1, 3))
    full = blocks(inner) == b * b
    if full.sum() >= 10:
        spread = blocks(np.where(kept, residual, 0)) / np.maximum(blocks(kept), 1)
        return float(np.sqrt(np.pi / 2) * np.percentile(spread[full], NOISE_PERCENTILE))
    values = residual[kept] if kept.sum() > 100 else residual[residual < 8]
    return float(np.sqrt(np.pi / 2) * values.mean()) if len(values) else 0.0


#: Re-blur sigma (px) of :func:`blur_level`.
REBLUR_PX = 1.5
#: Fewest edge pixels :func:`blur_level` reads a blur from.
MIN_EDGE_PX = 50


def gradient_magnitude(image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``np.hypot(*np.gradient(image))`` of an (H, W) float32 image at the pixels ``rows``,
    ``cols`` (N,) only: (N,) float32 (central differences, one-sided on the border)."""
    h, w = image.shape

    def difference(index: np.ndarray, size: int, axis: int) -> np.ndarray:
        lo, hi = np.maximum(index - 1, 0), np.minimum(index + 1, size - 1)
        before = image[lo, cols] if axis == 0 else image[rows, lo]
        after = image[hi, cols] if axis == 0 else image[rows, hi]
        return (after - before) / np.where(hi - lo == 2, np.float32(2.0), np.float32(1.0))
    return np.hypot(difference(rows, h, 0), difference(cols, w, 1))


def blur_level(color: np.ndarray, mask: np.ndarray) -> float | None:
    """Edge blur (Gaussian sigma, px) of (H, W, 3) uint8 ``color`` on the (H, W) bool ``mask``,
    or ``None`` with fewer than ``MIN_EDGE_PX`` edge pixels there.

    The re-blur gradient ratio (Zhuo & Sim, "Defocus map estimation from a single image",
    2011): at an edge blurred by ``σ``, the gradient magnitude falls by ``R =
    sqrt(σ² + σ₀²) / σ`` when the image is blurred again by ``σ₀``, so ``σ = σ₀ / sqrt(R² −
    1)``; the median over the Canny edges inside the mask (eroded by 3 px). A step edge of the
    pixel grid reads about 0.8 (the sampling's own width); readings add about in quadrature.
    """
    grey = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    edges = (cv2.Canny(grey, 30, 90) > 0) & inner
    if edges.sum() < MIN_EDGE_PX:
        return None
    level = grey.astype(np.float32)
    rows, cols = np.nonzero(edges)
    sharp = gradient_magnitude(level, rows, cols)
    soft = gradient_magnitude(cv2.GaussianBlur(level, (0, 0), REBLUR_PX), rows, cols)
    ratio = sharp / np.maximum(soft, 1e-6)
    ratio = ratio[(soft > 5.0) & (ratio > 1.0 + 1e-3)]
    if len(ratio) < MIN_EDGE_PX:
        return None
    return float(np.median(REBLUR_PX / np.sqrt(ratio**2 - 1.0)))


def matched_blur(background: float | None, rendered: float | None) -> float:
    """Blur sigma (px) to add to a rendered layer whose edges read ``rendered`` so that they
    read ``background`` (:func:`blur_level` readings; 0 when either is unknown or the
    background reads sharper)."""
    if background is None or rendered is None:
        return 0.0
    return float(np.sqrt(max(background**2 - rendered**2, 0.0)))


#: Gaussian sigma (px) of the unsharp mask's low pass.
SHARPEN_PX = 1.0
#: Unsharp-mask amounts :func:`sharpening` interpolates between (a step edge reads sharper
#: with each, up to about 1.2).
_AMOUNTS = np.linspace(0.0, 1.2, 13)


def unsharp(image: np.ndarray, amount: float) -> np.ndarray:
    """(H, W, C) float32 ``image + amount · (image − G_SHARPEN_PX(image))``."""
    return image + np.float32(amount) * (image - cv2.GaussianBlur(image, (0, 0), SHARPEN_PX))


@functools.lru_cache(maxsize=1)
def _step_readings() -> np.ndarray:
    """:func:`blur_level` of an anti-aliased step edge (a disk of radius 40 px on grey, 4x
    supersampled) after :func:`unsharp` by each of ``_AMOUNTS``: decreasing."""
    n = 128
    rows, cols = np.mgrid[0:4 * n, 0:4 * n] / 4.0
    disk = ((rows - n / 2) ** 2 + (cols - n / 2) ** 2 < 40.0**2).astype(np.float32)
    image = cv2.resize(disk, (n, n), interpolation=cv2.INTER_AREA)[..., None] * 120.0 + 60.0
    image = np.repeat(image, 3, axis=2).astype(np.float32)
    mask = np.ones((n, n), bool)
    return np.array([blur_level(np.clip(np.round(unsharp(image, a)), 0, 255).astype(np.uint8),
                                mask) for a in _AMOUNTS])


def sharpening(background: float | None, rendered: float | None) -> float:
    """Unsharp-mask amount that takes edges reading ``rendered`` to ``background`` (readings
    of :func:`blur_level`), 0 unless the background reads sharper: the amount that scales an
    anti-aliased step edge's reading by ``background / rendered`` (calibrated once on a
    synthetic edge; sharpening scales the readings of other edges about alike)."""
    if background is None or rendered is None or background >= rendered:
        return 0.0
    factors = _step_readings() / _step_readings()[0]  # decreasing from 1
    return float(np.interp(background / rendered, factors[::-1], _AMOUNTS[::-1]))


#: Spatial correlation (Gaussian sigma, px) of the sensor noise: demosaicing spreads it.
NOISE_CORRELATION_PX = 0.7
#: Share of the noise that differs between channels (the rest is luminance noise).
CHROMA_SHARE = 0.3


#: Half width (px) of the correlation kernel (3 sigma).
_NOISE_REACH = int(np.ceil(3 * NOISE_CORRELATION_PX))


def sensor_noise(rng: np.random.Generator, region: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 noise field: luminance plus a chroma share, spatially correlated.

    region: (H, W) bool where the noise is used; it is drawn only on the region grown by the
    correlation kernel's half width (the rest of the field does not reach it) and is 0
    farther out.
    """
    reach = cv2.dilate(region.astype(np.uint8), np.ones((2 * _NOISE_REACH + 1,) * 2, np.uint8))
    drawn = np.flatnonzero(reach)
    luma = rng.standard_normal((len(drawn), 1), dtype=np.float32)
    chroma = rng.standard_normal((len(drawn), 3), dtype=np.float32)
    field = np.zeros((region.size, 3), np.float32)
    field[drawn] = (1.0 - CHROMA_SHARE) * luma + CHROMA_SHARE * chroma
    size = 2 * _NOISE_REACH + 1
    return cv2.GaussianBlur(field.reshape(region.shape + (3,)), (size, size),
                            NOISE_CORRELATION_PX)


@functools.lru_cache(maxsize=1)
def _unit_noise_level() -> float:
    """What :func:`noise_level` measures on a flat grey image plus :func:`sensor_noise`: the
    noise added is scaled so that the same estimator reads the background's level on it."""
    field = sensor_noise(np.random.default_rng(0), np.ones((256, 256), bool)) * 4.0
    image = np.clip(np.round(128.0 + field), 0, 255).astype(np.uint8)
    return noise_level(image, np.ones((256, 256), bool)) / 4.0


def apply_sensor(color: np.ndarray, region: np.ndarray, config: SensorConfig, noise: float,
                 rng: np.random.Generator, blur: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 ``color`` with the sensor look applied inside ``region`` (H, W) bool.

    ``noise``: the background's :func:`noise_level`; ``blur``: its :func:`blur_level` (used
    when ``config.blur`` is ``measure``).

    Works on the region's bounding box grown by 16 px (its corner on the 8 px JPEG grid of
    the frame), so the cost follows the objects' size, not the frame's.
    """
    if not config.enabled or not region.any():
        return color
    h, w = region.shape
    rows = np.flatnonzero(region.any(axis=1))
    cols = np.flatnonzero(region.any(axis=0))
    r0, c0 = max(rows[0] - 16, 0) // 8 * 8, max(cols[0] - 16, 0) // 8 * 8
    r1, c1 = min(rows[-1] + 17, h), min(cols[-1] + 17, w)
    box = (slice(r0, r1), slice(c0, c1))
    part, inside = color[box], region[box]
    grown = cv2.dilate(inside.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    # masked in place (``where=``) rather than gathered and scattered: the same float32
    # operations on the same pixels, a third of the time
    inside3, grown3 = inside[..., None], grown[..., None]
    out = part.astype(np.float32)
    gain = rng.uniform(*config.gain, 3).astype(np.float32)
    np.multiply(out, gain, out=out, where=inside3)
    amount = 0.0
    if config.blur == "measure":
        rendered = blur_level(part, grown)
        sigma, amount = matched_blur(blur, rendered), sharpening(blur, rendered)
    else:
        sigma = float(rng.uniform(*config.blur_px))
    if sigma > 0.05:
        np.copyto(out, cv2.GaussianBlur(out, (0, 0), sigma), where=grown3)
    if amount > 0.01:
        np.copyto(out, unsharp(out, amount), where=grown3)
    if config.noise == "measure" and noise > 0:
        field = sensor_noise(rng, inside)
        np.multiply(field, noise / _unit_noise_level(), out=field)
        np.add(out, field, out=out, where=inside3)
    result = np.clip(np.round(out), 0, 255).astype(np.uint8)
    if config.jpeg_quality is not None:
        quality = int(rng.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(result, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            decoded = cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            result[grown] = decoded[grown]
    final = color.copy()
    np.copyto(final[box], result, where=grown3)
    return final

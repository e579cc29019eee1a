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
import numba
import numpy as np

from kgdata.compiled import listen
from kgdata.config import SensorConfig

listen()  # count this process's compilations of the kernels below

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
    if np.count_nonzero(edges) < MIN_EDGE_PX:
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
    drawn = np.count_nonzero(reach)
    luma = rng.standard_normal((drawn, 1), dtype=np.float32)
    chroma = rng.standard_normal((drawn, 3), dtype=np.float32)
    field = np.zeros(region.shape + (3,), np.float32)
    _scatter_noise(reach, luma, chroma, np.float32(1.0 - CHROMA_SHARE), np.float32(CHROMA_SHARE),
                   field)
    size = 2 * _NOISE_REACH + 1
    return cv2.GaussianBlur(field, (size, size), NOISE_CORRELATION_PX)


@numba.njit(cache=True)
def _scatter_noise(reach, luma, chroma, luma_share, chroma_share, field):
    """``field[reach] = luma_share · luma + chroma_share · chroma`` (float32), the draws in the
    order of ``reach``'s (H, W) nonzero pixels; writes (H, W, 3) ``field``."""
    height, width = reach.shape
    n = 0
    for y in range(height):
        for x in range(width):
            if reach[y, x]:
                for c in range(3):
                    field[y, x, c] = luma_share * luma[n, 0] + chroma_share * chroma[n, c]
                n += 1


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
    # the kernels below take contiguous arrays only (one compiled signature each)
    part, inside = color[box], np.ascontiguousarray(region[box])
    grown = cv2.dilate(inside.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    gain = rng.uniform(*config.gain, 3).astype(np.float32)
    out = _gained(np.ascontiguousarray(color), r0, c0, inside, gain)
    amount = 0.0
    if config.blur == "measure":
        rendered = blur_level(part, grown)
        sigma, amount = matched_blur(blur, rendered), sharpening(blur, rendered)
    else:
        sigma = float(rng.uniform(*config.blur_px))
    if sigma > 0.05:
        _take(out, cv2.GaussianBlur(out, (0, 0), sigma), grown)
    if amount > 0.01:
        _take(out, unsharp(out, amount), grown)
    field, scale = np.zeros((0, 0, 3), np.float32), np.float32(0.0)
    if config.noise == "measure" and noise > 0:
        field, scale = sensor_noise(rng, inside), np.float32(noise / _unit_noise_level())
    result = _quantized(out, field, scale, inside)
    if config.jpeg_quality is not None:
        quality = int(rng.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(result, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            decoded = cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            result[grown] = decoded[grown]
    final = color.copy()
    _paste(final, r0, c0, result, grown)
    return final


# The per-pixel steps of :func:`apply_sensor` as loops over its box: numpy's masked forms
# (``where=`` with a mask broadcast over the channels) cost ten times as much; the same
# float32 operations in the same order.


@numba.njit(cache=True)
def _gained(color, top, left, inside, gain):
    """(h, w, 3) float32 of the (H, W, 3) uint8 ``color``'s box at (``top``, ``left``) the
    shape of ``inside`` (h, w) bool, times the (3,) float32 ``gain`` on ``inside``."""
    height, width = inside.shape
    out = np.empty((height, width, 3), np.float32)
    for y in range(height):
        for x in range(width):
            for c in range(3):
                value = np.float32(color[top + y, left + x, c])
                out[y, x, c] = value * gain[c] if inside[y, x] else value
    return out


@numba.njit(cache=True)
def _take(out, source, mask):
    """``out[mask] = source[mask]``: (h, w, 3) float32 ``out`` and ``source``, (h, w) bool
    ``mask``."""
    height, width = mask.shape
    for y in range(height):
        for x in range(width):
            if mask[y, x]:
                for c in range(3):
                    out[y, x, c] = source[y, x, c]


@numba.njit(cache=True)
def _quantized(out, field, scale, inside):
    """(h, w, 3) uint8 ``clip(round(out + scale · field on inside), 0, 255)``: ``out``,
    ``field`` (h, w, 3) float32 (an empty ``field``: no noise), ``scale`` float32, ``inside``
    (h, w) bool."""
    height, width = inside.shape
    noisy = field.size > 0
    result = np.empty((height, width, 3), np.uint8)
    for y in range(height):
        for x in range(width):
            for c in range(3):
                value = out[y, x, c]
                if noisy and inside[y, x]:
                    value = value + field[y, x, c] * scale
                value = np.rint(value)
                result[y, x, c] = min(max(value, np.float32(0.0)), np.float32(255.0))
    return result


@numba.njit(cache=True)
def _paste(final, top, left, result, mask):
    """``final[box][mask] = result[mask]``, the box at (``top``, ``left``) of (H, W, 3) uint8
    ``final`` the shape of (h, w) bool ``mask``; ``result`` (h, w, 3) uint8."""
    height, width = mask.shape
    for y in range(height):
        for x in range(width):
            if mask[y, x]:
                for c in range(3):
                    final[top + y, left + x, c] = result[y, x, c]

"""Procedural materials for meshes without appearance: textures that look like objects.

Per category family (drawn per instance from a generator, so the same seed gives the same look):

- ``bottle``, ``can``: a printed label band (base colour, stripes and rows of text-like marks)
  around the body; plastic or glass (bottle) or brushed metal (can) above and below it;
- ``mug``, ``bowl``: a glaze (smooth colour with slow variation) with a pattern: plain, rings,
  dots or a band;
- everything else (``camera``, ``laptop``, distractors): plastic or metal finishes (a grey or
  dark colour, fine grain, brushed lines for metal).

UVs are cylindrical about the NOCS y axis for the round families (``u`` = angle / 2π,
``v`` = height + 0.5; faces across the seam are unwrapped so the texture repeats cleanly) and
box-projected along each face's dominant normal axis otherwise.

Colours are display (sRGB) values whose albedo is kept within the range real materials'
albedos span (:data:`kgdata.color.ALBEDO_BOUNDS`, by :func:`kgdata.color.bounded_albedo`, the
bound known appearance is clamped to): a texel of 5/255 is a black no surface has, and renders
darker than any real object beside it. These materials are drawn for models without appearance
and for models whose appearance is unknown (:attr:`kgdata.mesh.appearance.Appearance.kind`).
Printed labels and coloured plastics use strong process and spot colours, so their colours
are drawn saturated.
"""

from __future__ import annotations

import cv2
import numpy as np

from kgdata.color import ALBEDO_BOUNDS, bounded_albedo, to_display
from kgdata.mesh.appearance import Appearance, Material

#: Side of the procedural textures (pixels).
TEXTURE_PX = 256
#: Darkest display level a plastic is drawn at: the display value of the darkest albedo.
DARKEST_DISPLAY = float(to_display(np.float64(ALBEDO_BOUNDS[0])))
_ROUND = {"bottle", "can", "mug", "bowl"}


def cylindrical_uv(corners: np.ndarray) -> np.ndarray:
    """(F, 3, 2) float32 UVs of (F, 3, 3) NOCS corners: angle about y and height."""
    u = np.arctan2(corners[..., 2], corners[..., 0]) / (2 * np.pi) + 0.5
    across = u.max(axis=1, keepdims=True) - u.min(axis=1, keepdims=True) > 0.5
    u = np.where(across & (u < 0.5), u + 1.0, u)  # the seam: keep each face contiguous
    return np.stack([u, corners[..., 1] + 0.5], axis=-1).astype(np.float32)


def box_uv(corners: np.ndarray) -> np.ndarray:
    """(F, 3, 2) float32 UVs of (F, 3, 3) corners projected along each face's main axis."""
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    axis = np.abs(normal).argmax(axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # (F, 2) the two axes in the face's plane
    uv = np.take_along_axis(corners, keep[:, None, :].repeat(3, axis=1), axis=2)
    return (uv + 0.5).astype(np.float32)


def _noise(rng: np.random.Generator, cells: int, size: int = TEXTURE_PX) -> np.ndarray:
    """(size, size) smooth noise in about [-1, 1] (bicubic upsampled cells x cells grid)."""
    grid = rng.normal(0.0, 1.0, (cells, cells)).astype(np.float32)
    return cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)


def _hue_color(rng: np.random.Generator, saturation=(0.45, 1.0), value=(0.55, 1.0),
               ) -> np.ndarray:
    """(3,) RGB in [0, 1] of a random hue."""
    hsv = np.uint8([[[rng.integers(0, 180), rng.uniform(*saturation) * 255,
                      rng.uniform(*value) * 255]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0] / 255.0


def _label_texture(rng: np.random.Generator, metal_ends: bool) -> tuple[np.ndarray, float]:
    """A label band around a bottle or can body; returns (image float RGB, roughness)."""
    n = TEXTURE_PX
    body = (np.array([0.75, 0.76, 0.78]) if metal_ends else _hue_color(rng, (0.0, 0.8)))
    image = np.tile(body, (n, n, 1)).astype(np.float32)
    if metal_ends:  # brushed metal: fine horizontal streaks
        streaks = cv2.resize(rng.normal(0, 1, (n, 8)).astype(np.float32), (n, n))
        image *= 1.0 + 0.06 * streaks[..., None]
    low, high = sorted(rng.uniform(0.15, 0.85, 2))
    if high - low < 0.25:
        low, high = max(0.05, low - 0.15), min(0.95, high + 0.15)
    rows = slice(int((1 - high) * n), int((1 - low) * n))  # image row 0 = v 1
    label = _hue_color(rng)
    image[rows] = label
    band = image[rows]
    accent = _hue_color(rng)
    height = band.shape[0]
    for _ in range(int(rng.integers(1, 4))):  # stripes across the label
        y0 = int(rng.integers(0, max(1, height - 4)))
        band[y0:y0 + int(rng.integers(2, max(3, height // 6)))] = accent
    ink = np.array([0.05, 0.05, 0.05]) if label.mean() > 0.5 else np.array([0.95, 0.95, 0.95])
    for _ in range(int(rng.integers(4, 12))):  # rows of text-like marks
        y0, x0 = int(rng.integers(0, max(1, height - 3))), int(rng.integers(0, n - 40))
        glyph_h = int(rng.integers(2, 6))
        for x in range(x0, min(n, x0 + int(rng.integers(30, 120))), 4):
            if rng.random() < 0.75:
                band[y0:y0 + glyph_h, x:x + 3] = ink
    return image, float(rng.uniform(0.25, 0.6))


def _glaze_texture(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A glazed mug or bowl: colour, slow variation and a pattern."""
    n = TEXTURE_PX
    white = rng.random() < 0.4  # white and cream ceramics are the most common
    base = _hue_color(rng, (0.0, 0.12), (0.85, 0.98)) if white else _hue_color(
        rng, (0.1, 0.7), (0.45, 0.97))
    image = np.tile(base, (n, n, 1)).astype(np.float32)
    image *= (1.0 + 0.05 * _noise(rng, 6))[..., None]
    second = _hue_color(rng)
    pattern = rng.choice(["plain", "rings", "dots", "band"])
    v, u = np.mgrid[0:n, 0:n] / n
    if pattern == "rings":
        period = rng.uniform(0.08, 0.25)
        image[(v % period) < period * rng.uniform(0.15, 0.4)] = second
    elif pattern == "dots":
        spacing, radius = rng.uniform(0.06, 0.15), rng.uniform(0.01, 0.03)
        du, dv = (u % spacing) - spacing / 2, (v % spacing) - spacing / 2
        image[du**2 + dv**2 < radius**2] = second
    elif pattern == "band":
        centre = rng.uniform(0.2, 0.8)
        image[np.abs(v - centre) < rng.uniform(0.04, 0.15)] = second
    return image, float(rng.uniform(0.1, 0.4))


def _finish_texture(rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    """Plastic or metal: (image, roughness, metallic)."""
    n = TEXTURE_PX
    metal = rng.random() < 0.4
    level = rng.uniform(0.45, 0.8) if metal else rng.uniform(DARKEST_DISPLAY, 0.6)
    tint = 1.0 + rng.uniform(-0.05, 0.05, 3)
    image = np.full((n, n, 3), level, np.float32) * tint
    grain = 0.04 * rng.normal(0, 1, (n, n)).astype(np.float32)
    if metal:
        grain = 0.05 * cv2.resize(rng.normal(0, 1, (n, 4)).astype(np.float32), (n, n))
    image *= (1.0 + grain + 0.04 * _noise(rng, 5))[..., None]
    return image, float(rng.uniform(0.25, 0.5) if metal else rng.uniform(0.4, 0.9)), (
        float(rng.uniform(0.5, 0.9)) if metal else 0.0)


def procedural_appearance(vertices: np.ndarray, faces: np.ndarray, category: str,
                          rng: np.random.Generator, size: int = TEXTURE_PX) -> Appearance:
    """A textured appearance for a mesh without one.

    Parameters
    ----------
    vertices, faces
        (V, 3) NOCS-frame vertices and (F, 3) faces.
    category
        Picks the family of materials (module docstring).
    rng
        Draws the instance's look.
    size
        Side of the texture (pixels).
    """
    corners = np.asarray(vertices, float)[np.asarray(faces)]
    metallic = 0.0
    if category in ("bottle", "can"):
        image, roughness = _label_texture(rng, metal_ends=category == "can")
        metallic = 0.6 if category == "can" else 0.0
    elif category in ("mug", "bowl"):
        image, roughness = _glaze_texture(rng)
    else:
        image, roughness, metallic = _finish_texture(rng)
    uv = cylindrical_uv(corners) if category in _ROUND else box_uv(corners)
    texture = np.round(bounded_albedo(image) * 255.0).astype(np.uint8)
    if size != TEXTURE_PX:
        texture = cv2.resize(texture, (size, size), interpolation=cv2.INTER_AREA)
    material = Material(f"procedural_{category}", np.ones(4), texture, roughness, metallic,
                        "procedural")
    return Appearance([material], np.zeros(len(faces), np.int32), uv)

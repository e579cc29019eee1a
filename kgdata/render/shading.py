"""Shading of the colour image from the normal pass: randomised lights and materials.

In linear light, as a camera sees it: the albedo (display values, sRGB-encoded) is decoded
(:func:`to_linear`), lit, and the result encoded again (:func:`to_display`), so half the
irradiance shows as about 73 % of the display level, not 50 % (shading in display values makes
every slope and shadow too dark). Blinn-Phong, two-sided (a normal facing away from the camera
is flipped, so the inside of a bowl is lit): ``colour = albedo · (ambient + Σ E_l v_l max(0,
n·l)) + Σ E_l v_l k_s max(0, n·h)^p``, with a sun (directional, irradiance ``E``, visibility
``v`` from the shadow pass) and point lights (``E / d²``, ``v = 1``). The albedo is the albedo
pass (textures, material and vertex colours) times a per-frame tint; per object a roughness
(``k_s = 0.5 (1 − roughness)``, ``p = 8 + 120 (1 − roughness)``) and a metallic share (metals
have a weaker diffuse term and highlights tinted by the albedo). The light set is drawn per
frame and, optionally, scaled to the background's table (:func:`random_lighting`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from kgdata.config import LightConfig
from kgdata.render.background import Plane


def to_linear(display: np.ndarray) -> np.ndarray:
    """sRGB display values in [0, 1] -> linear light (IEC 61966-2-1), same shape and dtype."""
    display = np.asarray(display)
    return np.where(display <= 0.04045, display / 12.92,
                    ((display + 0.055) / 1.055) ** 2.4).astype(display.dtype)


def to_display(linear: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] -> sRGB display values (the inverse of :func:`to_linear`)."""
    linear = np.asarray(linear)
    return np.where(linear <= 0.0031308, linear * 12.92,
                    1.055 * np.maximum(linear, 0.0031308) ** (1 / 2.4) - 0.055
                    ).astype(linear.dtype)


@dataclass
class Lighting:
    """One frame's lights in the camera frame.

    Attributes
    ----------
    ambient
        Ambient level.
    sun
        (3,) direction the light travels, irradiance, (3,) RGB colour in [0, 1].
    points
        Per point light: (3,) position (m), irradiance at 1 m, (3,) colour.
    """

    ambient: float
    sun: tuple[np.ndarray, float, np.ndarray]
    points: list[tuple[np.ndarray, float, np.ndarray]]


#: Share of the frame's pixels, the brightest, that :func:`table_statistics` reads the
#: illuminant's colour from.
BRIGHT_SHARE = 0.03
#: Channel level (8-bit) from which a pixel counts as clipped.
CLIPPED = 250


def table_statistics(color: np.ndarray, mask: np.ndarray) -> tuple[float, np.ndarray]:
    """Mean luminance (in [0, 1]) of the table and white balance (3,) of the light (mean RGB /
    its mean) as the camera recorded it.

    color: (H, W, 3) uint8 RGB background; mask: (H, W) bool table pixels. The light's colour
    is the mean colour of the brightest ``BRIGHT_SHARE`` of the frame's unclipped pixels (the
    bright-pixels estimate, Joze et al., "The role of bright pixels in illumination
    estimation", 2012: the brightest surfaces of a scene, white and grey objects, walls and
    highlights, are mostly neutral); not the table's colour: a green cloth is not a green light
    (and a camera that white-balances makes the light look neutral).
    """
    pixels = color[mask].astype(np.float64) / 255.0 if mask.any() else (
        color.reshape(-1, 3).astype(np.float64) / 255.0)
    luminance = float(pixels.mean(axis=0) @ np.array([0.2126, 0.7152, 0.0722]))
    flat = color.reshape(-1, 3)
    unclipped = flat[flat.max(axis=1) < CLIPPED].astype(np.float64)
    if len(unclipped) == 0:
        return luminance, np.ones(3)
    level = unclipped @ np.array([0.2126, 0.7152, 0.0722])
    bright = unclipped[level >= np.quantile(level, 1.0 - BRIGHT_SHARE)].mean(axis=0)
    return luminance, bright / max(float(bright.mean()), 1e-6)


def table_irradiance(lighting: Lighting, plane: Plane) -> tuple[float, float]:
    """(total, sun) irradiance on the table top at the plane point nearest the camera."""
    normal = np.asarray(plane.normal)
    table = -plane.offset * normal
    sun = lighting.sun[1] * max(0.0, float(-lighting.sun[0] @ normal))
    total = lighting.ambient + sun
    for position, irradiance, _ in lighting.points:
        offset = position - table
        distance2 = float(offset @ offset)
        total += irradiance / distance2 * max(0.0, float(offset @ normal) / np.sqrt(distance2))
    return total, sun


def random_lighting(rng: np.random.Generator, plane: Plane, config: LightConfig,
                    table: tuple[float, np.ndarray] | None = None) -> Lighting:
    """Ambient, a sun from above the table and ``config.point_lights`` lights over it.

    With ``table`` (:func:`table_statistics`) and ``config.match_background``, every level is
    scaled so that the table top would show the background's own table luminance for a
    table albedo drawn from ``config.table_albedo`` (display values; the match is made in
    linear light: objects neither glow nor sink), and the
    light colours lean towards the light's white balance measured in the frame by
    ``config.white_balance`` (at most ±15 % per channel).
    """
    normal = np.asarray(plane.normal)
    table_point = -plane.offset * normal  # the plane point nearest the camera
    sun = -normal + rng.normal(0.0, 0.45, 3)
    sun /= np.linalg.norm(sun)
    points = []
    for _ in range(config.point_lights):
        position = table_point + normal * rng.uniform(0.3, 1.2) + rng.uniform(-0.6, 0.6, 3)
        points.append((position, float(rng.uniform(*config.point)), 1.0 - rng.uniform(0, 0.2, 3)))
    lighting = Lighting(float(rng.uniform(*config.ambient)),
                        (sun, float(rng.uniform(*config.sun)), 1.0 - rng.uniform(0, 0.15, 3)),
                        points)
    if table is None or not config.match_background:
        return lighting
    luminance, balance = table
    target = float(to_linear(np.float64(luminance))
                   / to_linear(np.float64(rng.uniform(*config.table_albedo))))
    total, _ = table_irradiance(lighting, plane)
    gain = target / max(total, 1e-6)
    lean = np.clip(1.0 + config.white_balance * (np.asarray(balance) - 1.0), 0.85, 1.15)
    return Lighting(lighting.ambient * gain,
                    (sun, lighting.sun[1] * gain, lighting.sun[2] * lean),
                    [(p, e * gain, tone * lean) for p, e, tone in lighting.points])


def coverage_fill(ids: np.ndarray, depth: np.ndarray, alpha: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Object index + 1 and depth also on the partly covered pixels just outside the instance
    pass (3x3 neighbourhood), for shading anti-aliased edges.

    ids, depth: (H, W) instance pass; alpha: (H, W) uint8 coverage. Returns (H, W) uint8 ids
    and (H, W) float32 depth, equal to the inputs wherever ``ids > 0``.
    """
    kernel = np.ones((3, 3), np.uint8)
    edge = (ids == 0) & (alpha > 0)
    grown_ids = cv2.dilate(ids, kernel)
    out_ids = np.where(edge, grown_ids, ids).astype(np.uint8)
    nearest = -cv2.dilate(np.where(ids > 0, -depth, -np.inf).astype(np.float32), kernel)
    out_depth = np.where(edge & np.isfinite(nearest), nearest, depth).astype(np.float32)
    return out_ids, out_depth


def shade(normals_rgba: np.ndarray, albedo_rgba: np.ndarray, ids: np.ndarray,
          depth: np.ndarray, rotations: np.ndarray, tints: np.ndarray, roughness: np.ndarray,
          metallic: np.ndarray, lighting: Lighting, rays: np.ndarray,
          sun_visibility: np.ndarray | None = None) -> np.ndarray:
    """Shaded colour of the object pixels.

    Parameters
    ----------
    normals_rgba
        (H, W, 4) uint8 normal pass (premultiplied object-frame normals).
    albedo_rgba
        (H, W, 4) uint8 albedo pass (premultiplied display colour).
    ids, depth
        (H, W) object index + 1 (0 = none) and depth (m) of the pixels to shade
        (:func:`coverage_fill` extends them onto edge pixels).
    rotations
        (N, 3, 3) object-to-camera rotations; tints: (N, 3) per-frame albedo gains;
        roughness, metallic: (N,) in [0, 1].
    rays
        (H, W, 3) float32 camera rays of the pixels at z = 1 (``pixel_rays`` of the camera, or
        a window of them: all the per-pixel inputs may be the same window of the frame).
    sun_visibility
        (H, W) fraction of the sun each pixel sees (shadows), or ``None`` (fully lit).

    Returns
    -------
    (H, W, 3) float32 colour in [0, 1] (display values); 0 where ``ids`` is 0.
    """
    out = np.zeros(ids.shape + (3,), np.float32)
    where = ids > 0
    if not where.any():
        return out
    f32 = np.float32
    index = ids[where].astype(np.intp) - 1
    rgba = normals_rgba[where]
    local = rgba[:, :3] * (f32(2.0) / np.maximum(rgba[:, 3:4], 1).astype(f32)) - f32(1.0)
    normal = np.empty_like(local)
    for k in np.unique(index):  # per object: an (n, 3) @ (3, 3) product
        chosen = index == k
        normal[chosen] = local[chosen] @ rotations[k].astype(f32).T
    normal /= np.maximum(np.sqrt(np.einsum("ni,ni->n", normal, normal)), f32(1e-6))[:, None]
    point = rays[where] * depth[where][:, None]
    view = point / -np.maximum(np.sqrt(np.einsum("ni,ni->n", point, point)), f32(1e-6))[:, None]
    normal *= np.where(np.einsum("ni,ni->n", normal, view) < 0, f32(-1.0), f32(1.0))[:, None]
    colour_px = albedo_rgba[where]
    base = np.minimum(colour_px[:, :3] / np.maximum(colour_px[:, 3:4], 1).astype(f32), f32(1.0))
    base = to_linear(np.clip(base * tints.astype(f32)[index], f32(0.0), f32(1.0)))
    rough = roughness.astype(f32)[index][:, None]
    metal = metallic.astype(f32)[index][:, None]
    diffuse = base * (f32(1.0) - f32(0.8) * metal)
    specular = (f32(0.5) * (f32(1.0) - rough)) * ((f32(1.0) - metal) + metal * base)
    exponent = f32(8.0) + f32(120.0) * (f32(1.0) - rough[:, 0])
    color = diffuse * f32(lighting.ambient)
    sun_seen = None if sun_visibility is None else sun_visibility[where]
    lights = [(-lighting.sun[0][None, :].astype(f32), f32(lighting.sun[1]), lighting.sun[2],
               sun_seen)]
    for position, irradiance, tone in lighting.points:
        offset = position.astype(f32) - point
        distance2 = np.einsum("ni,ni->n", offset, offset)
        lights.append((offset / np.sqrt(distance2)[:, None], f32(irradiance) / distance2, tone,
                       None))
    for direction, irradiance, tone, seen in lights:
        cosine = np.maximum(np.einsum("ni,ni->n", np.broadcast_to(direction, normal.shape),
                                      normal), f32(0.0))
        half = direction + view
        half /= np.maximum(np.sqrt(np.einsum("ni,ni->n", half, half)), f32(1e-6))[:, None]
        highlight = np.maximum(np.einsum("ni,ni->n", normal, half), f32(0.0)) ** exponent
        highlight[cosine <= 0] = 0.0
        weight = irradiance if seen is None else irradiance * seen
        color += (np.asarray(tone, f32) * np.reshape(weight, (-1, 1))) * (
            diffuse * cosine[:, None] + specular * highlight[:, None])
    out[where] = to_display(np.clip(color, 0.0, 1.0))
    return out

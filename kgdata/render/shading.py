"""Shading of the colour image from the normal pass: randomised lights and materials.

Blinn-Phong, two-sided (a normal facing away from the camera is flipped, so the inside of a
bowl is lit): ``colour = albedo · (ambient + Σ E_l max(0, n·l)) + Σ E_l k_s max(0, n·h)^p``,
with a sun (directional, irradiance ``E``) and point lights (``E / d²``). Per instance an albedo
and a roughness (``k_s = 0.5 (1 − roughness)``, ``p = 8 + 120 (1 − roughness)``); per frame a
tint of the albedo and new lights.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kgdata.config import LightConfig
from kgdata.render.background import Plane
from kgdata.render.camera import Intrinsics, pixel_rays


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


def random_lighting(rng: np.random.Generator, plane: Plane, config: LightConfig) -> Lighting:
    """Ambient, a sun from above the table and ``config.point_lights`` lights over it."""
    normal = np.asarray(plane.normal)
    table = -plane.offset * normal  # the plane point nearest the camera
    sun = -normal + rng.normal(0.0, 0.45, 3)
    sun /= np.linalg.norm(sun)
    points = []
    for _ in range(config.point_lights):
        position = table + normal * rng.uniform(0.3, 1.2) + rng.uniform(-0.6, 0.6, 3)
        points.append((position, float(rng.uniform(*config.point)), 1.0 - rng.uniform(0, 0.2, 3)))
    return Lighting(float(rng.uniform(*config.ambient)),
                    (sun, float(rng.uniform(*config.sun)), 1.0 - rng.uniform(0, 0.15, 3)),
                    points)


def shade(normals_rgba: np.ndarray, ids: np.ndarray, depth: np.ndarray,
          rotations: np.ndarray, albedo: np.ndarray, roughness: np.ndarray, lighting: Lighting,
          intrinsics: Intrinsics) -> np.ndarray:
    """Shaded colour of the object pixels.

    Parameters
    ----------
    normals_rgba
        (H, W, 4) uint8 normal pass (premultiplied object-frame normals).
    ids, depth
        (H, W) instance pass: object index + 1 (0 = none) and depth (m).
    rotations
        (N, 3, 3) object-to-camera rotations; albedo: (N, 3) in [0, 1]; roughness: (N,).

    Returns
    -------
    (H, W, 3) float32 linear colour in [0, 1]; 0 where ``ids`` is 0.
    """
    out = np.zeros(ids.shape + (3,), np.float32)
    where = ids > 0
    if not where.any():
        return out
    index = ids[where].astype(np.int64) - 1
    rgba = normals_rgba[where].astype(np.float32)
    alpha = np.maximum(rgba[:, 3:4], 1.0)
    normal = np.einsum("nij,nj->ni", rotations[index], rgba[:, :3] / alpha * 2.0 - 1.0)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-6)
    point = pixel_rays(intrinsics)[where] * depth[where][:, None]
    view = -point / np.maximum(np.linalg.norm(point, axis=1, keepdims=True), 1e-6)
    normal *= np.where((normal * view).sum(axis=1, keepdims=True) < 0, -1.0, 1.0)
    base = albedo[index]
    rough = roughness[index][:, None]
    specular, exponent = 0.5 * (1.0 - rough), 8.0 + 120.0 * (1.0 - rough)
    color = base * lighting.ambient
    lights = [(-lighting.sun[0][None, :], lighting.sun[1], lighting.sun[2])]
    for position, irradiance, tone in lighting.points:
        offset = position - point
        distance2 = (offset**2).sum(axis=1, keepdims=True)
        lights.append((offset / np.sqrt(distance2), irradiance / distance2, tone))
    for direction, irradiance, tone in lights:
        cosine = np.clip((normal * direction).sum(axis=1, keepdims=True), 0.0, None)
        half = direction + view
        half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-6)
        highlight = np.clip((normal * half).sum(axis=1, keepdims=True), 0.0, None) ** exponent
        color = color + irradiance * tone * (base * cosine + specular * highlight * (cosine > 0))
    out[where] = np.clip(color, 0.0, 1.0)
    return out

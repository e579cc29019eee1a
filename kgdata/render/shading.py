"""Shading of the colour image from the normal pass: randomised lights and materials.

In linear light, as a camera sees it: the albedo (display values, sRGB-encoded) is decoded
(:func:`kgdata.color.to_linear`), lit, and the result encoded again
(:func:`kgdata.color.to_display`), so half the
irradiance shows as about 73 % of the display level, not 50 % (shading in display values makes
every slope and shadow too dark). Blinn-Phong, two-sided (a normal facing away from the camera
is flipped, so the inside of a bowl is lit): ``colour = albedo · (ambient(n) + Σ E_l v_l max(0,
n·l)) + Σ E_l v_l k_s max(0, n·h)^p``, with a sun (directional, irradiance ``E``, visibility
``v`` from the shadow pass) and point lights (``E / d²``, ``v = 1``). A room's ambient light
comes from above, the ceiling and walls, and from below only as the table's bounce
(hemisphere lighting: ``ambient(n) = A ((1 + n·u) / 2 + ρ (1 − n·u) / 2)``, ``u`` the
table's up normal, ``ρ`` the table's albedo: a side gets about half of what a top gets, an
underside the bounce; a uniform ambient term lit the underside of every object like its top).
The albedo is the albedo pass (textures, material and vertex colours) times a per-frame tint;
per object a roughness (``k_s = 0.5 (1 − roughness)``, ``p = 8 + 120 (1 − roughness)``) and a
metallic share (metals have a weaker diffuse term and highlights tinted by the albedo; the
ambient light a metal does not scatter, ``0.8 · metallic`` of it, it reflects: that share of
the albedo sees ``ambient(r)``, the ambient light along the mirror direction ``r``, so a metal
top mirrors the bright sky and a flank the mix of sky and table, instead of turning dark
grey). The light set is drawn per frame and, optionally, scaled to the background's table
(:func:`random_lighting`).

Exposure: a white surface lit as the table comes out no brighter than the frame's brightest
real surfaces (:func:`kgdata.render.background.white_level`), and the linear colour goes
through a tone curve (:func:`tone_curve`) instead of a clip: linear up to a knee (``knee`` of
that white level), then a Reinhard shoulder ``k + (1 − k) t / (1 + t)``, ``t = (v − k) / (1 −
k)`` (slope 1 at the knee, approaching the display's white only as ``v → ∞``), applied to the
largest channel and the others scaled alike, so a highlight keeps its hue and a lit white flank
its gradient (a clip turned every white or light object under a bright light into a flat 255
silhouette). The ambient terms are scaled by a per-pixel ambient visibility (the contact
occlusion of :mod:`kgdata.render.contact`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numba
import numpy as np

from kgdata.color import LUMA, to_linear
from kgdata.compiled import listen
from kgdata.config import LightConfig
from kgdata.render.background import Plane, white_level

listen()  # count this process's compilations of the kernels below


@dataclass
class Lighting:
    """One frame's lights in the camera frame.

    Attributes
    ----------
    ambient
        Ambient level: the irradiance of a surface facing ``up``.
    sun
        (3,) direction the light travels, irradiance, (3,) RGB colour in [0, 1].
    points
        Per point light: (3,) position (m), irradiance at 1 m, (3,) colour.
    up, ground
        (3,) the table's unit up normal and its linear albedo: the ambient light of a surface
        facing ``n`` is ``ambient · ((1 + n·up) / 2 + ground · (1 − n·up) / 2)``; the defaults
        (0, 1) make it uniform.
    knee
        Linear level where the tone curve leaves the identity (:func:`tone_curve`); 1 or more
        clips at 1 instead.
    """

    ambient: float
    sun: tuple[np.ndarray, float, np.ndarray]
    points: list[tuple[np.ndarray, float, np.ndarray]]
    up: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ground: float = 1.0
    knee: float = 1.0


class TableStatistics(NamedTuple):
    """What :func:`table_statistics` reads of a frame: the table's mean linear luminance, the
    light's white balance (3,) and the frame's white level (linear, :func:`white_level`)."""

    luminance: float
    balance: np.ndarray
    white: float = 1.0


#: Share of the frame's pixels, the brightest, that :func:`table_statistics` reads the
#: illuminant's colour from.
BRIGHT_SHARE = 0.03
#: Channel level (8-bit) from which a pixel counts as clipped.
CLIPPED = 250


def table_statistics(color: np.ndarray, mask: np.ndarray) -> TableStatistics:
    """Mean linear luminance (in [0, 1]) of the table, white balance (3,) of the light (mean
    RGB / its mean) as the camera recorded it and the frame's white level.

    color: (H, W, 3) uint8 RGB background; mask: (H, W) bool table pixels. The light's colour
    is the mean colour of the brightest ``BRIGHT_SHARE`` of the frame's unclipped pixels (the
    bright-pixels estimate, Joze et al., "The role of bright pixels in illumination
    estimation", 2012: the brightest surfaces of a scene, white and grey objects, walls and
    highlights, are mostly neutral); not the table's colour: a green cloth is not a green light
    (and a camera that white-balances makes the light look neutral). The luminance is averaged
    in linear light, as the lights are matched (the display values' mean, linearised, reads a
    grained or patterned table darker than the light it reflects). The white level is where
    the frame's brightest surfaces come out (:func:`white_level`).
    """
    pixels = color[mask] if mask.any() else color.reshape(-1, 3)
    luminance = float(to_linear(pixels.astype(np.float64) / 255.0).mean(axis=0) @ LUMA)
    flat = color.reshape(-1, 3)
    unclipped = flat[flat.max(axis=1) < CLIPPED].astype(np.float64)
    white = white_level(color)
    if len(unclipped) == 0:
        return TableStatistics(luminance, np.ones(3), white)
    level = unclipped @ LUMA
    bright = unclipped[level >= np.quantile(level, 1.0 - BRIGHT_SHARE)].mean(axis=0)
    return TableStatistics(luminance, bright / max(float(bright.mean()), 1e-6), white)


def irradiance(lighting: Lighting, point: np.ndarray, normal: np.ndarray) -> tuple[float, float]:
    """(total, sun) irradiance on a surface at ``point`` (3,) (m, camera frame) facing the
    unit ``normal`` (3,)."""
    sun = lighting.sun[1] * max(0.0, float(-lighting.sun[0] @ normal))
    total = float(_hemisphere(float(lighting.ambient), np.asarray(lighting.up, np.float64),
                              float(lighting.ground), np.asarray(normal, np.float64))) + sun
    for position, level, _ in lighting.points:
        offset = position - point
        distance2 = float(offset @ offset)
        total += level / distance2 * max(0.0, float(offset @ normal) / np.sqrt(distance2))
    return total, sun


def table_irradiance(lighting: Lighting, plane: Plane) -> tuple[float, float]:
    """(total, sun) irradiance on the table top at the plane point nearest the camera."""
    normal = np.asarray(plane.normal)
    return irradiance(lighting, -plane.offset * normal, normal)


def random_lighting(rng: np.random.Generator, plane: Plane, config: LightConfig,
                    table: TableStatistics | None = None,
                    ) -> Lighting:
    """Ambient, a sun from above the table and ``config.point_lights`` lights over it.

    With ``table`` (:func:`table_statistics`) and ``config.match_background``, every level is
    scaled so that the table top would show the background's own table luminance for a
    table albedo drawn from ``config.table_albedo`` (display values; the match is made in
    linear light: objects neither glow nor sink), the ambient light comes from above with the
    table's bounce from below (``Lighting.up``, ``Lighting.ground``: that albedo), and the
    light colours lean towards the light's white balance measured in the frame by
    ``config.white_balance`` (at most ±15 % per channel). With ``config.tone`` =
    ``shoulder`` the drawn albedo is raised to at least ``luminance · white_albedo / white``
    so that a white surface (``config.white_albedo``) lit as the table comes out no brighter
    than the frame's white level (its brightest real surfaces; a table bright beside them is
    a light table, not a strong light). Without them the ambient light is uniform and the
    white level 1. The tone curve's knee is
    ``config.knee`` times the white level (``shoulder``), or 1 (``clip``).
    """
    normal = np.asarray(plane.normal)
    table_point = -plane.offset * normal  # the plane point nearest the camera
    sun = -normal + rng.normal(0.0, 0.45, 3)
    sun /= np.linalg.norm(sun)
    points = []
    for _ in range(config.point_lights):
        position = table_point + normal * rng.uniform(0.3, 1.2) + rng.uniform(-0.6, 0.6, 3)
        points.append((position, float(rng.uniform(*config.point)), 1.0 - rng.uniform(0, 0.2, 3)))
    knee = config.knee if config.tone == "shoulder" else 1.0
    lighting = Lighting(float(rng.uniform(*config.ambient)),
                        (sun, float(rng.uniform(*config.sun)), 1.0 - rng.uniform(0, 0.15, 3)),
                        points, knee=knee)
    if table is None or not config.match_background:
        return lighting
    luminance, balance, white = table
    albedo = float(to_linear(np.float64(rng.uniform(*config.table_albedo))))
    if config.tone == "shoulder":
        albedo = max(albedo, min(luminance * config.white_albedo / white, config.white_albedo))
    target = luminance / albedo
    total, _ = table_irradiance(lighting, plane)
    gain = target / max(total, 1e-6)
    lean = np.clip(1.0 + config.white_balance * (np.asarray(balance) - 1.0), 0.85, 1.15)
    return Lighting(lighting.ambient * gain,
                    (sun, lighting.sun[1] * gain, lighting.sun[2] * lean),
                    [(p, e * gain, tone * lean) for p, e, tone in lighting.points], normal,
                    albedo, knee * white if config.tone == "shoulder" else 1.0)


def coverage_fill(ids: np.ndarray, depth: np.ndarray, alpha: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Object index + 1 and depth also on the partly covered pixels just outside the instance
    pass (3x3 neighbourhood), for shading anti-aliased edges.

    ids, depth: (H, W) instance pass; alpha: (H, W) uint8 coverage. Returns (H, W) uint8 ids
    and (H, W) float32 depth, equal to the inputs wherever ``ids > 0``; on a pixel without an
    object but with coverage, the largest index and the nearest object depth of its
    neighbourhood (with no object near, its depth stays, or on the border of the image
    becomes the largest float32).
    """
    ids, depth = _read_only(ids, np.uint8), _read_only(depth, np.float32)
    out_ids, out_depth = ids.copy(), depth.copy()
    _fill_edges(ids, depth, _read_only(alpha, np.uint8), out_ids, out_depth)
    return out_ids, out_depth


def _read_only(array: np.ndarray, dtype=None) -> np.ndarray:
    """A C-contiguous read-only view of ``array`` (a copy where it is not contiguous or not of
    ``dtype``), as the kernels here are handed their inputs: numba compiles a signature for
    read-only arrays apart from writable ones, and frames pass either (the camera's rays are
    read-only, a window of them a writable copy), so one signature serves all and
    :mod:`kgdata.render.warm` caches it."""
    view = np.ascontiguousarray(array, dtype).view()
    view.flags.writeable = False
    return view


_FLOAT32_MAX = float(np.finfo(np.float32).max)


@numba.njit(cache=True)
def _fill_edges(ids, depth, alpha, out_ids, out_depth):
    """:func:`coverage_fill`'s loop: writes the edge pixels of ``out_ids``, ``out_depth``
    (copies of ``ids``, ``depth``)."""
    height, width = ids.shape
    for y in range(height):
        for x in range(width):
            if ids[y, x] != 0 or alpha[y, x] == 0:
                continue
            grown, nearest = ids[y, x], np.float32(np.inf)
            for row in range(max(y - 1, 0), min(y + 2, height)):
                for col in range(max(x - 1, 0), min(x + 2, width)):
                    index = ids[row, col]
                    if index > 0:
                        grown = max(grown, index)
                        nearest = min(nearest, depth[row, col])
            if nearest == np.inf and (y in (0, height - 1) or x in (0, width - 1)):
                # as the cv2.dilate of the negated depths this loop replaced: it padded the
                # border with the lowest finite float32, not -inf
                nearest = np.float32(_FLOAT32_MAX)
            out_ids[y, x] = grown
            if nearest < np.inf:
                out_depth[y, x] = nearest


def shade(normals_rgba: np.ndarray, albedo_rgba: np.ndarray, ids: np.ndarray,
          depth: np.ndarray, rotations: np.ndarray, tints: np.ndarray, roughness: np.ndarray,
          metallic: np.ndarray, lighting: Lighting, rays: np.ndarray,
          sun_visibility: np.ndarray | None = None,
          ambient_visibility: np.ndarray | None = None) -> np.ndarray:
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
    ambient_visibility
        (H, W) fraction of the ambient light each pixel receives (contact occlusion), or
        ``None`` (all of it).
    Returns
    -------
    (H, W, 3) float32 colour in [0, 1] (display values); 0 where ``ids`` is 0.
    """
    f32 = np.float32
    sun_direction, sun_irradiance, sun_tone = lighting.sun
    visible = _read_only(np.ones(ids.shape, f32) if sun_visibility is None
                         else sun_visibility, f32)
    ambient_seen = _read_only(np.ones(ids.shape, f32) if ambient_visibility is None
                              else ambient_visibility, f32)
    points = lighting.points
    out = np.zeros(ids.shape + (3,), f32)
    _shade_pixels(_read_only(normals_rgba), _read_only(albedo_rgba), _read_only(ids),
                  _read_only(depth, f32), _read_only(rays, f32), rotations.astype(f32),
                  tints.astype(f32), roughness.astype(f32), metallic.astype(f32),
                  f32(lighting.ambient),
                  np.asarray(lighting.up, f32), f32(lighting.ground),
                  (-np.asarray(sun_direction)).astype(f32), f32(sun_irradiance),
                  np.asarray(sun_tone, f32), visible, ambient_seen, f32(lighting.knee),
                  np.array([p for p, _, _ in points], f32).reshape(-1, 3),
                  np.array([e for _, e, _ in points], f32),
                  np.array([t for _, _, t in points], f32).reshape(-1, 3), out)
    return out


@numba.njit(cache=True, inline="always")
def _srgb_decode(v):
    return v / np.float32(12.92) if v <= 0.04045 else ((v + np.float32(0.055))
                                                     / np.float32(1.055)) ** np.float32(2.4)


@numba.njit(cache=True, inline="always")
def _srgb_encode(v):
    return v * np.float32(12.92) if v <= 0.0031308 else (
        np.float32(1.055) * v ** np.float32(1 / 2.4) - np.float32(0.055))


@numba.njit(cache=True)
def tone_curve(value, knee):
    """Display-referred linear level of the linear level ``value`` (float32 scalars): the
    identity up to ``knee``, then the Reinhard shoulder ``k + (1 − k) t / (1 + t)``, ``t = (v −
    k) / (1 − k)`` (slope 1 at the knee, below 1 for every finite value); a knee of 1 or more
    clips at 1."""
    if value <= knee:
        return value
    if knee >= np.float32(1.0):
        return np.float32(1.0)
    room = np.float32(1.0) - knee
    t = (value - knee) / room
    return knee + room * t / (np.float32(1.0) + t)


@numba.njit(cache=True, inline="always")
def _hemisphere(ambient, up, ground, direction):
    """The ambient light arriving along the unit ``direction`` (:class:`Lighting`)."""
    return _hemisphere_along(ambient, up, ground, direction[0], direction[1], direction[2])


@numba.njit(cache=True, inline="always")
def _hemisphere_along(ambient, up, ground, x, y, z):
    """:func:`_hemisphere` of the direction (``x``, ``y``, ``z``)."""
    facing = x * up[0] + y * up[1] + z * up[2]
    return ambient * np.float32(0.5) * ((np.float32(1.0) + facing)
                                        + ground * (np.float32(1.0) - facing))


@numba.njit(cache=True, inline="always")
def _albedo(level, alpha, tint):
    """Linear albedo of one channel: the premultiplied display ``level`` (uint8) over the
    coverage ``alpha`` (float32, at least 1), times ``tint`` (float32)."""
    value = min(level / alpha, np.float32(1.0))
    return _srgb_decode(min(max(value * tint, np.float32(0.0)), np.float32(1.0)))


@numba.njit(cache=True)
def _shade_pixels(normals_rgba, albedo_rgba, ids, depth, rays, rotations, tints, roughness,
                  metallic, ambient, up, ground, sun_toward, sun_irradiance, sun_tone,
                  sun_visibility, ambient_visibility, knee, point_positions, point_irradiance,
                  point_tones, out):
    """:func:`shade`'s loop over the pixels (float32 throughout); writes ``out``.

    Vectors are held as scalars (3-element arrays cost a memory round trip per operation)."""
    height, width = ids.shape
    f1, f0 = np.float32(1.0), np.float32(0.0)
    # the albedo of every level of a fully covered pixel (most are), per object and channel:
    # 256 decodes an object instead of three a pixel
    opaque = np.empty((len(tints), 3, 256), np.float32)
    for k in range(len(tints)):
        for i in range(3):
            for level in range(256):
                opaque[k, i, level] = _albedo(np.uint8(level), np.float32(255.0), tints[k, i])
    for y in range(height):
        for x in range(width):
            k = np.int64(ids[y, x]) - 1
            if k < 0:
                continue
            scale = np.float32(2.0) / np.float32(max(normals_rgba[y, x, 3], 1))
            local0 = normals_rgba[y, x, 0] * scale - f1
            local1 = normals_rgba[y, x, 1] * scale - f1
            local2 = normals_rgba[y, x, 2] * scale - f1
            n0 = rotations[k, 0, 0] * local0 + rotations[k, 0, 1] * local1 + rotations[
                k, 0, 2] * local2
            n1 = rotations[k, 1, 0] * local0 + rotations[k, 1, 1] * local1 + rotations[
                k, 1, 2] * local2
            n2 = rotations[k, 2, 0] * local0 + rotations[k, 2, 1] * local1 + rotations[
                k, 2, 2] * local2
            length = max(np.sqrt(n0**2 + n1**2 + n2**2), np.float32(1e-6))
            n0, n1, n2 = n0 / length, n1 / length, n2 / length
            px, py, pz = rays[y, x, 0] * depth[y, x], rays[y, x, 1] * depth[y, x], rays[
                y, x, 2] * depth[y, x]
            length = max(np.sqrt(px * px + py * py + pz * pz), np.float32(1e-6))
            v0, v1, v2 = -px / length, -py / length, -pz / length
            if n0 * v0 + n1 * v1 + n2 * v2 < 0:
                n0, n1, n2 = n0 * np.float32(-1.0), n1 * np.float32(-1.0), n2 * np.float32(-1.0)
            coverage = albedo_rgba[y, x, 3]
            if coverage == 255:
                b0, b1, b2 = (opaque[k, 0, albedo_rgba[y, x, 0]],
                              opaque[k, 1, albedo_rgba[y, x, 1]],
                              opaque[k, 2, albedo_rgba[y, x, 2]])
            else:
                alpha = np.float32(max(coverage, 1))
                b0 = _albedo(albedo_rgba[y, x, 0], alpha, tints[k, 0])
                b1 = _albedo(albedo_rgba[y, x, 1], alpha, tints[k, 1])
                b2 = _albedo(albedo_rgba[y, x, 2], alpha, tints[k, 2])
            rough, metal = roughness[k], metallic[k]
            occlusion = ambient_visibility[y, x]
            sky = _hemisphere_along(ambient, up, ground, n0, n1, n2) * occlusion
            seen = n0 * v0 + n1 * v1 + n2 * v2
            mirrored_sky = _hemisphere_along(
                ambient, up, ground, np.float32(2.0) * seen * n0 - v0,
                np.float32(2.0) * seen * n1 - v1, np.float32(2.0) * seen * n2 - v2) * occlusion
            exponent = np.float32(8.0) + np.float32(120.0) * (f1 - rough)
            # the material's response, the same for every light
            scatter = f1 - np.float32(0.8) * metal
            d0, d1, d2 = b0 * scatter, b1 * scatter, b2 * scatter
            gloss = np.float32(0.5) * (f1 - rough)
            s0 = gloss * ((f1 - metal) + metal * b0)
            s1 = gloss * ((f1 - metal) + metal * b1)
            s2 = gloss * ((f1 - metal) + metal * b2)
            c0 = d0 * sky + np.float32(0.8) * metal * b0 * mirrored_sky
            c1 = d1 * sky + np.float32(0.8) * metal * b1 * mirrored_sky
            c2 = d2 * sky + np.float32(0.8) * metal * b2 * mirrored_sky
            for light in range(1 + len(point_irradiance)):
                if light == 0:
                    t0, t1, t2 = sun_toward[0], sun_toward[1], sun_toward[2]
                    irradiance = sun_irradiance * sun_visibility[y, x]
                    tone0, tone1, tone2 = sun_tone[0], sun_tone[1], sun_tone[2]
                else:
                    j = light - 1
                    ox = point_positions[j, 0] - px
                    oy = point_positions[j, 1] - py
                    oz = point_positions[j, 2] - pz
                    distance2 = ox * ox + oy * oy + oz * oz
                    distance = np.sqrt(distance2)
                    t0, t1, t2 = ox / distance, oy / distance, oz / distance
                    irradiance = point_irradiance[j] / distance2
                    tone0, tone1, tone2 = point_tones[j, 0], point_tones[j, 1], point_tones[j, 2]
                cosine = max(n0 * t0 + n1 * t1 + n2 * t2, f0)
                h0, h1, h2 = t0 + v0, t1 + v1, t2 + v2
                length = max(np.sqrt(h0**2 + h1**2 + h2**2), np.float32(1e-6))
                highlight = f0
                if cosine > 0:
                    highlight = max((n0 * h0 + n1 * h1 + n2 * h2) / length, f0) ** exponent
                c0 += tone0 * irradiance * (d0 * cosine + s0 * highlight)
                c1 += tone1 * irradiance * (d1 * cosine + s1 * highlight)
                c2 += tone2 * irradiance * (d2 * cosine + s2 * highlight)
            peak = max(c0, c1, c2)
            scale = f1
            if knee < f1 and peak > knee:  # else a clip, per channel
                scale = tone_curve(peak, knee) / peak
            out[y, x, 0] = _srgb_encode(min(max(c0 * scale, f0), f1))
            out[y, x, 1] = _srgb_encode(min(max(c1 * scale, f0), f1))
            out[y, x, 2] = _srgb_encode(min(max(c2 * scale, f0), f1))

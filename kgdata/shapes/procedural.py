"""Procedural instances of the six NOCS categories, with intra-class variation.

Every instance is a ``trimesh.Trimesh`` in metres, in the canonical NOCS orientation, centred at
the centre of its tight bounding box, with at most ~4000 faces. The conventions were measured
on the published SPD prior (``mean_points_emb.npy``), the reference that every normalised
instance must match:

- y is up for every category; bottle, bowl and can are lathe solids about the y axis.
- bottle: wide body at the bottom, shoulder, narrow neck and cap at +y; sometimes a jar
  (short wide neck, tall cap).
- bowl: opening at +y (wide rim on top, narrow foot at the bottom), walls with thickness.
- can: closed cylinder, from flat (h/d ~0.4) to tall (h/d ~2); the ends differ as in the prior:
  the bottom is a conical chime down to a foot ring with the base pushed up inside it, the
  top a lid recessed 5-8 mm inside a rolled rim.
- mug: cup open at +y with wall thickness; the handle is on the +x side, so the bounding box
  reaches further to +x than to -x from the cup axis.
- laptop: hinge along z (z = width, the longest side); the base lies in the xz plane at the
  bottom (keyboard face +y) and runs from the hinge at -x towards the user at +x; the lid rises
  from the hinge, tilted back towards -x (opening angle 95-130 degrees).
- camera: box body with width along z (longest), height along y, depth along x; the lens
  protrudes along +x, towards +z and below the body centre; an SLR (variant ``slr``) has a
  viewfinder hump on top (+y), a compact (``compact``) none and sometimes a grip at the -z end.

Parts are closed surfaces (watertight each); an instance is their concatenation, not a boolean
union. Randomness comes only from the generator passed in.
"""

from __future__ import annotations

import numpy as np
import trimesh

CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")

#: Revolve's axis is z; this rotation takes it to the canonical y (x stays, z -> y, y -> -z).
_Z_TO_Y = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)
#: Takes the revolve axis z to +x (lens axis).
_Z_TO_X = np.array([[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1]], dtype=float)

_SECTIONS = 48  # around a lathe: smooth enough for 2048-point templates, ~2k faces per part


def lathe(profile: np.ndarray, sections: int = _SECTIONS, axis: str = "y") -> trimesh.Trimesh:
    """Revolve a closed 2D profile about the canonical ``axis``.

    Parameters
    ----------
    profile
        (P, 2) float (radius, height) in metres, counter-clockwise in the (r, h) plane, first and
        last points on the axis (r = 0) so that the solid is closed and its normals point out.
    sections
        Number of segments around the axis.
    axis
        ``"y"`` (symmetry axis of bottles, bowls, cans, mugs) or ``"x"`` (camera lens).
    """
    transform = _Z_TO_Y if axis == "y" else _Z_TO_X
    return trimesh.creation.revolve(profile, sections=sections, transform=transform)


def slab(extents: np.ndarray, transform: np.ndarray | None = None,
         subdivisions: int = 3) -> trimesh.Trimesh:
    """A box of ``extents`` (3,) m, centred at the origin then moved by ``transform`` (4, 4).

    Subdivided (each step x4 faces) so that flat parts carry a face density comparable to the
    lathe parts, as scanned meshes do.
    """
    box = trimesh.creation.box(extents=extents, transform=transform)
    for _ in range(subdivisions):
        box = box.subdivide()
    return box


def _quarter(n: int) -> np.ndarray:
    """(n,) angles in (0, pi/2]: the wall curve parameter, start excluded."""
    return np.linspace(0.0, np.pi / 2, n + 1)[1:]


def _bottle(rng: np.random.Generator, variant: str | None) -> dict[str, trimesh.Trimesh]:
    jar = rng.random() < 0.25 if variant is None else variant == "jar"
    if jar:  # supplement-jar proportions (GSO jars: 0.09-0.15 m tall, d/h ~0.6)
        height = rng.uniform(0.10, 0.16)
        radius = height * rng.uniform(0.27, 0.37)
        neck_r = radius * rng.uniform(0.70, 0.85)
        neck_len = height * rng.uniform(0.02, 0.05)
        shoulder = height * rng.uniform(0.05, 0.10)
        cap_h, cap_r = height * rng.uniform(0.10, 0.16), neck_r * rng.uniform(1.02, 1.06)
    else:
        height = rng.uniform(0.15, 0.30)
        radius = height * rng.uniform(0.13, 0.20)
        neck_r = radius * rng.uniform(0.28, 0.45)
        neck_len = height * rng.uniform(0.10, 0.22)
        shoulder = height * rng.uniform(0.12, 0.25)
        cap_h, cap_r = height * rng.uniform(0.04, 0.07), neck_r * rng.uniform(1.10, 1.25)
    sleeve = 0.4 * cap_h  # the cap reaches down over the neck finish
    neck_top = height - cap_h + sleeve
    body_top = neck_top - neck_len - shoulder
    bevel, punt = 0.08 * radius, 0.05 * radius
    waist = rng.uniform(0.0, 0.06)
    side_y = np.linspace(bevel, body_top, 8)
    side_r = radius * (1 - waist * np.sin(np.pi * (side_y - bevel) / (body_top - bevel)) ** 2)
    s = np.linspace(0.0, 1.0, 9)[1:]
    shoulder_r = neck_r + (radius - neck_r) * (1 + np.cos(np.pi * s)) / 2
    body = np.vstack([
        [[0.0, punt], [radius - bevel, 0.0]],
        np.column_stack([side_r, side_y]),
        np.column_stack([shoulder_r, body_top + shoulder * s]),
        [[neck_r, neck_top], [0.0, neck_top]],
    ])
    y0, e = height - cap_h, 0.1 * cap_h
    cap = np.array([[0.0, y0 + e], [cap_r - e, y0 + e], [cap_r, y0], [cap_r, height - e],
                    [cap_r - e, height], [0.0, height]])
    return {"body": lathe(body), "cap": lathe(cap, sections=32)}


def _bowl(rng: np.random.Generator, variant: str | None) -> dict[str, trimesh.Trimesh]:
    radius = rng.uniform(0.10, 0.22) / 2
    height = float(np.clip(radius * rng.uniform(0.5, 1.0), 0.04, 0.12))
    foot_r = radius * rng.uniform(0.40, 0.60)
    foot_h = height * rng.uniform(0.04, 0.10)
    wall, floor = rng.uniform(0.003, 0.006), rng.uniform(0.004, 0.008)
    power = rng.uniform(0.7, 1.3)  # < 1 steep sides, > 1 flared
    theta = _quarter(10)
    outer_r = foot_r + (radius - foot_r) * np.sin(theta) ** power
    outer_y = foot_h + (height - foot_h) * (1 - np.cos(theta))
    inner_r0, inner_y0 = foot_r - wall, foot_h + floor
    inner_r = inner_r0 + (radius - wall - inner_r0) * np.sin(theta) ** power
    inner_y = inner_y0 + (height - inner_y0) * (1 - np.cos(theta))
    profile = np.vstack([
        [[0.0, 0.4 * foot_h], [0.85 * foot_r, 0.4 * foot_h], [0.9 * foot_r, 0.0],
         [foot_r, 0.0], [foot_r, foot_h]],
        np.column_stack([outer_r, outer_y]),
        np.column_stack([inner_r, inner_y])[::-1],
        [[inner_r0, inner_y0], [0.0, inner_y0]],
    ])
    return {"bowl": lathe(profile, sections=64)}


def _can(rng: np.random.Generator, variant: str | None) -> dict[str, trimesh.Trimesh]:
    radius = rng.uniform(0.05, 0.11) / 2
    height = float(np.clip(2 * radius * np.exp(rng.uniform(np.log(0.4), np.log(2.0))), 0.03, 0.2))
    rim, lid_recess = rng.uniform(0.002, 0.004), min(rng.uniform(0.005, 0.008), 0.1 * height)
    # bottom end: a conical chime down to a foot ring, the base disc pushed up inside it, so the
    # bottom is a wide dense ring and the top a flat lid inside a rolled rim (as in the prior)
    chime = min(rng.uniform(0.005, 0.009), 0.12 * height)
    foot_r = radius * rng.uniform(0.80, 0.88)
    base_up = min(rng.uniform(0.003, 0.005), 0.06 * height)
    side_y = np.linspace(chime, height - 3 * rim, 24)
    beads = rng.integers(0, 2) * rng.integers(3, 8)  # ribs on about half of the cans
    rel = (side_y - side_y[0]) / (side_y[-1] - side_y[0])
    ribbed = (rel > 0.2) & (rel < 0.8)
    side_r = radius - 0.4 * rim * ribbed * np.sin(np.pi * beads * (rel - 0.2) / 0.6) ** 2
    profile = np.vstack([
        [[0.0, base_up], [foot_r - 0.15 * radius, base_up], [foot_r - 0.05 * radius, 0.0],
         [foot_r, 0.0]],
        np.column_stack([side_r, side_y]),
        [[radius + 0.3 * rim, height - 1.5 * rim], [radius - rim, height],
         [radius - 2 * rim, height - lid_recess], [0.0, height - lid_recess]],
    ])
    return {"can": lathe(profile)}


def _tube(centre: np.ndarray, radii: tuple[float, float], around: int = 12) -> trimesh.Trimesh:
    """Closed tube of elliptic section swept along a planar curve in the xy plane.

    Parameters
    ----------
    centre
        (K, 3) float curve points (m), z = 0.
    radii
        Section semi-axes (m): in the curve's plane, and along z.
    """
    tangent = np.gradient(centre, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross([0.0, 0.0, 1.0], tangent)
    phi = np.linspace(0, 2 * np.pi, around, endpoint=False)
    rings = (centre[:, None] + radii[0] * np.cos(phi)[None, :, None] * normal[:, None]
             + radii[1] * np.sin(phi)[None, :, None] * np.array([0.0, 0.0, 1.0]))
    k = len(centre)
    idx = np.arange(k * around).reshape(k, around)
    a, b = idx[:-1], idx[1:]
    a1, b1 = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    side = np.concatenate([np.stack([a, b, b1], -1), np.stack([a, b1, a1], -1)]).reshape(-1, 3)
    start, end = k * around, k * around + 1  # cap centres
    j = np.arange(around)
    caps = np.concatenate([
        np.column_stack([np.full(around, start), idx[0, j], idx[0, (j + 1) % around]]),
        np.column_stack([np.full(around, end), idx[-1, (j + 1) % around], idx[-1, j]]),
    ])
    mesh = trimesh.Trimesh(np.vstack([rings.reshape(-1, 3), centre[[0, -1]]]),
                           np.vstack([side, caps]))
    if mesh.volume < 0:  # the winding above is consistent; only the sign is unknown
        mesh.invert()
    return mesh


def _mug(rng: np.random.Generator, variant: str | None) -> dict[str, trimesh.Trimesh]:
    radius = rng.uniform(0.07, 0.10) / 2
    height = rng.uniform(0.08, 0.12)
    base_r = radius * rng.uniform(0.85, 1.0)
    wall, floor, bevel = rng.uniform(0.003, 0.005), rng.uniform(0.005, 0.008), 0.003
    side_y = np.linspace(bevel, height, 10)

    def outer(y: np.ndarray) -> np.ndarray:
        return base_r + (radius - base_r) * y / height

    inner_y = np.linspace(height, floor + bevel, 10)
    profile = np.vstack([
        [[0.0, 0.0], [base_r - bevel, 0.0]],
        np.column_stack([outer(side_y), side_y]),
        np.column_stack([outer(inner_y) - wall, inner_y]),
        [[base_r - wall - bevel, floor], [0.0, floor]],
    ])
    cup = lathe(profile, sections=64)
    # handle: a superellipse arc from the upper to the lower attachment, ends buried in the wall
    reach = rng.uniform(0.022, 0.035)
    half = height * rng.uniform(0.28, 0.36)
    mid = height * rng.uniform(0.45, 0.55)
    squareness = rng.uniform(0.6, 1.0)
    t = np.linspace(0, np.pi, 28)
    sin_t, cos_t = np.sin(t), np.cos(t)
    y = mid + half * np.sign(cos_t) * np.abs(cos_t) ** squareness
    root = outer(y) - wall / 2
    x = root + reach * np.abs(sin_t) ** squareness
    thick = rng.uniform(0.004, 0.006)
    handle = _tube(np.column_stack([x, y, np.zeros_like(x)]),
                   (thick, thick * rng.uniform(1.0, 1.6)))
    return {"cup": cup, "handle": handle}


def _hinged(angle: float, length: float, thickness: float, hinge_y: float) -> np.ndarray:
    """(4, 4) pose of a lid box (extents length, thickness, width) rotated about the z hinge.

    ``angle`` is the opening angle (rad) from the base direction +x; the lid lies behind the
    hinge line x = 0 (towards -x for angles over 90 degrees).
    """
    u = np.array([np.cos(angle), np.sin(angle), 0.0])  # along the lid, away from the hinge
    n = np.array([-np.sin(angle), np.cos(angle), 0.0])  # lid thickness, to its back
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = u, n, [0.0, 0.0, 1.0]
    pose[:3, 3] = np.array([0.0, hinge_y, 0.0]) + u * length / 2 + n * thickness / 2
    return pose


def _laptop(rng: np.random.Generator, variant: str | None) -> dict[str, trimesh.Trimesh]:
    width = rng.uniform(0.30, 0.38)
    angle = np.deg2rad(rng.uniform(95.0, 130.0))
    lid_ratio = rng.uniform(0.92, 1.0)
    # keep the depth (x) with the lid open below the width, so z stays the longest side
    depth = width * min(rng.uniform(0.60, 0.70), 0.9 / (1 + lid_ratio * abs(np.cos(angle))))
    base_t, lid_t = rng.uniform(0.012, 0.022), rng.uniform(0.005, 0.009)
    base = slab(np.array([depth, base_t, width]),
                trimesh.transformations.translation_matrix([depth / 2, base_t / 2, 0.0]))
    lid = slab(np.array([depth * lid_ratio, lid_t, width * rng.uniform(0.97, 1.0)]),
               _hinged(angle, depth * lid_ratio, lid_t, base_t / 2))
    return {"base": base, "lid": lid}


def _camera(rng: np.random.Generator, variant: str | None) -> dict[str, trimesh.Trimesh]:
    width = rng.uniform(0.10, 0.15)  # z
    height = width * rng.uniform(0.50, 0.62)  # y, body only
    depth = width * rng.uniform(0.30, 0.42)  # x, body only
    parts = {"body": slab(np.array([depth, height, width]))}
    lens_r = height * rng.uniform(0.30, 0.42)
    lens_len = width * rng.uniform(0.12, 0.25)
    lens_z = width * rng.uniform(0.03, 0.12)
    lens_y = -height * rng.uniform(0.05, 0.15)
    ring = rng.uniform(0.85, 0.95)
    profile = np.array([[0.0, 0.0], [lens_r, 0.0], [lens_r, 0.45 * lens_len],
                        [ring * lens_r, 0.5 * lens_len], [ring * lens_r, lens_len],
                        [0.75 * lens_r, lens_len], [0.75 * lens_r, 0.93 * lens_len],
                        [0.0, 0.93 * lens_len]])
    lens = lathe(profile, axis="x")
    lens.apply_translation([depth / 2 - 0.002, lens_y, lens_z])  # 2 mm into the front face
    parts["lens"] = lens
    slr = rng.random() < 0.7 if variant is None else variant == "slr"
    if slr:  # viewfinder hump over the lens, a truncated prism
        hump_h, hump_w, hump_d = height * rng.uniform(0.12, 0.25), 1.6 * lens_r, 0.7 * depth
        corners = np.array([[sx * hump_d / 2, 0.0, sz * hump_w / 2]
                            for sx in (-1, 1) for sz in (-1, 1)])
        top = corners * [0.6, 0.0, 0.7] + [0.0, hump_h, 0.0]
        hump = trimesh.convex.convex_hull(np.vstack([corners, top]))
        hump.apply_translation([0.0, height / 2 - 0.001, lens_z])
        for _ in range(3):
            hump = hump.subdivide()
        parts["hump"] = hump
    if not slr and rng.random() < 0.6:  # compact camera: hand grip at the -z end of the front face
        # the lens stays the part reaching furthest to +x, as on real cameras
        grip_w = width * rng.uniform(0.15, 0.22)
        grip_d = min(rng.uniform(0.010, 0.020), 0.4 * lens_len)
        centre = [depth / 2 + grip_d / 2 - 0.002, -0.05 * height, -width / 2 + grip_w / 2]
        parts["grip"] = slab(np.array([grip_d + 0.004, 0.85 * height, grip_w]),
                             trimesh.transformations.translation_matrix(centre), subdivisions=2)
    return parts


_BUILDERS = {"bottle": _bottle, "bowl": _bowl, "camera": _camera, "can": _can,
             "laptop": _laptop, "mug": _mug}

#: Discrete sub-types a caller may force (``variant=``); otherwise the generator draws them.
VARIANTS: dict[str, tuple[str, ...]] = {"bottle": ("bottle", "jar"), "camera": ("slr", "compact")}


def generate_parts(category: str, rng: np.random.Generator,
                   variant: str | None = None) -> dict[str, trimesh.Trimesh]:
    """The parts of one instance (e.g. bottle ``body`` and ``cap``), in one shared frame.

    The frame is the canonical one of :func:`generate_instance`: metres, NOCS orientation,
    origin at the centre of the tight bounding box of all parts together.

    Raises
    ------
    ValueError
        ``category`` is not one of the six NOCS categories, or ``variant`` is not one of
        ``VARIANTS[category]``.
    """
    if category not in _BUILDERS:
        raise ValueError(f"no generator for category {category!r}; known: {', '.join(CATEGORIES)}")
    if variant is not None and variant not in VARIANTS.get(category, ()):
        raise ValueError(f"category {category!r} has no variant {variant!r}")
    parts = _BUILDERS[category](rng, variant)
    lo = np.min([p.bounds[0] for p in parts.values()], axis=0)
    hi = np.max([p.bounds[1] for p in parts.values()], axis=0)
    for part in parts.values():
        part.apply_translation(-(lo + hi) / 2)
    return parts


def generate_instance(category: str, rng: np.random.Generator,
                      variant: str | None = None) -> trimesh.Trimesh:
    """One random instance of ``category``: metres, canonical NOCS frame, bbox-centred.

    Parameters
    ----------
    category
        One of ``CATEGORIES``.
    rng
        The only source of randomness: the same generator state gives the same vertices.
    variant
        Force a sub-type from ``VARIANTS[category]`` (e.g. ``"jar"``); ``None`` draws it.
    """
    return trimesh.util.concatenate(list(generate_parts(category, rng, variant).values()))

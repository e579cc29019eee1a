"""A procedural tabletop RGB-D frame with an exactly known table plane.

Scene (world frame: x right, y forward along the floor, z up; the table top is z = 0): a camera
0.5-0.9 m above the table, pitched down 30-55 degrees; a finite wooden table top (a slab on four
legs), a tiled floor below and a wall beyond; one or two boxes standing on the table. Depth is
exact ray casting against planes and boxes in numpy, reported in the OpenCV camera frame
(x right, y down, z forward): depth = z in millimetres, 0 where no surface is hit.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kgdata.geometry import camera_rays

#: Surface ids of the ``labels`` map.
NOTHING, FLOOR, WALL, TABLE_TOP, TABLE_SIDE, CLUTTER = range(6)

_MAX_DEPTH_MM = 65535  # uint16; farther hits are stored as 0 (no depth)


class Background(NamedTuple):
    """One synthetic background frame.

    Attributes
    ----------
    color
        (H, W, 3) uint8, RGB.
    depth
        (H, W) uint16 millimetres, 0 = no depth.
    intrinsics
        Pinhole intrinsics, same keys as the shared data's ``intrinsics.json``.
    plane
        Table plane in the camera frame: ``normal`` (3,) unit, pointing up out of the table,
        and ``offset`` d (m) with ``normal . X + d = 0``; also the table-top corners (4, 3) m.
    labels
        (H, W) uint8 surface id per pixel (``TABLE_TOP`` = the visible table top).
    """

    color: np.ndarray
    depth: np.ndarray
    intrinsics: dict
    plane: dict
    labels: np.ndarray


def ray_plane(origin: np.ndarray, dirs: np.ndarray, normal: np.ndarray,
              offset: float) -> np.ndarray:
    """Ray parameter t (..,) of the hit with plane ``normal . X + offset = 0``; inf if none.

    origin: (3,), dirs: (..., 3); hits behind the origin count as none.
    """
    denom = dirs @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -(origin @ normal + offset) / denom
    return np.where(np.isfinite(t) & (t > 0), t, np.inf)


def ray_box(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, rotation: np.ndarray,
            half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slab test of rays against an oriented box.

    Parameters
    ----------
    origin
        (3,) ray origin; dirs: (..., 3) directions (same frame).
    centre, rotation, half
        Box centre (3,), box-to-frame rotation (3, 3) and half extents (3,).

    Returns
    -------
    t
        (...,) entry parameter (inf where missed or behind the origin).
    normal
        (..., 3) outward face normal at the entry point, in the frame of ``dirs``.
    """
    o = (origin - centre) @ rotation  # into the box frame
    d = dirs @ rotation
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    # 0/0 (ray inside a slab face plane and parallel to it) must not decide the hit
    near = np.nan_to_num(np.fmin(t1, t2), nan=-np.inf, posinf=np.inf, neginf=-np.inf)
    far = np.nan_to_num(np.fmax(t1, t2), nan=np.inf, posinf=np.inf, neginf=-np.inf)
    t_in, t_out = near.max(axis=-1), far.min(axis=-1)
    hit = (t_in <= t_out) & (t_in > 0)
    axis = np.argmax(near, axis=-1)
    sign = -np.sign(np.take_along_axis(d, axis[..., None], axis=-1))
    normal = np.eye(3)[axis] * sign
    return np.where(hit, t_in, np.inf), normal @ rotation.T


def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wood(u: np.ndarray, v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(..., 3) float RGB in [0, 1] of wood grain at table coordinates u (along grain), v (m)."""
    light = rng.uniform([0.55, 0.38, 0.22], [0.80, 0.60, 0.40])
    dark = light * rng.uniform(0.55, 0.75)
    freq, wobble = rng.uniform(25.0, 60.0), rng.uniform(0.2, 0.6)
    phases = rng.uniform(0, 2 * np.pi, 3)
    rings = v * freq + wobble * (np.sin(u * 3.1 + phases[0]) + 0.5 * np.sin(u * 7.7 + phases[1])
                                 + 0.25 * np.sin(v * 13.0 + u * 2.0 + phases[2]))
    grain = (0.5 + 0.5 * np.sin(2 * np.pi * rings)) ** 3
    planks = 0.9 + 0.1 * np.cos(np.floor(v / rng.uniform(0.12, 0.2)) * 2.4)  # board to board
    return (light + (dark - light) * grain[..., None]) * planks[..., None]


def _tiles(x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(..., 3) float RGB in [0, 1] of a tiled floor at world coordinates x, y (m)."""
    size = rng.uniform(0.3, 0.6)
    base = rng.uniform(0.35, 0.7) * rng.uniform([0.9, 0.9, 0.85], [1.0, 1.0, 1.0])
    fx, fy = np.mod(x / size, 1.0), np.mod(y / size, 1.0)
    grout = (np.minimum(fx, 1 - fx) < 0.02) | (np.minimum(fy, 1 - fy) < 0.02)
    tone = 1 + 0.06 * np.sin(np.floor(x / size) * 12.9898 + np.floor(y / size) * 78.233)
    return np.where(grout[..., None], base * 0.6, base * tone[..., None])


def make_table_background(rng: np.random.Generator, width: int = 640, height: int = 480,
                          fx: float = 577.5, fy: float = 577.5, cx: float = 319.5,
                          cy: float = 239.5) -> Background:
    """Render one random tabletop RGB-D frame (CAMERA intrinsics by default).

    Parameters
    ----------
    rng
        The only source of randomness.
    width, height, fx, fy, cx, cy
        Pinhole intrinsics in pixels.

    Returns
    -------
    Background
        colour (H, W, 3) uint8 RGB, depth (H, W) uint16 mm, intrinsics, table plane, labels.
    """
    cam_h = rng.uniform(0.5, 0.9)
    pitch = np.deg2rad(rng.uniform(30.0, 55.0))
    # camera -> world: columns are the camera x (right), y (down), z (forward) axes
    forward = np.array([0.0, np.cos(pitch), -np.sin(pitch)])
    right = np.array([1.0, 0.0, 0.0])
    r_wc = np.column_stack([right, np.cross(forward, right), forward])
    eye = np.array([0.0, 0.0, cam_h])
    dirs = camera_rays(width, height, fx, fy, cx, cy) @ r_wc.T  # world frame, t = depth

    # table: the image centre and the bottom centre both fall on the top, with margins
    half_fov = np.arctan2(height / 2, fy)
    y_centre = cam_h / np.tan(pitch)
    y_bottom = cam_h / np.tan(pitch + half_fov)
    table_rot = _yaw(np.deg2rad(rng.uniform(-10.0, 10.0)))
    table_half = np.array([rng.uniform(0.5, 0.9),
                           (y_centre - y_bottom) / 2 + rng.uniform(0.15, 0.4), 0.015])
    table_centre = np.array([rng.uniform(-0.15, 0.15), (y_centre + y_bottom) / 2, -0.015])
    table_h = rng.uniform(0.70, 0.78)
    wall_y = table_centre[1] + table_half[1] + rng.uniform(0.3, 1.5)

    boxes = []  # per box: (entry t (H, W), entry normal (H, W, 3), label)
    t_top, n_top = ray_box(eye, dirs, table_centre, table_rot, table_half)
    boxes.append((t_top, n_top, TABLE_TOP))
    leg = np.array([0.025, 0.025, (table_h - 0.03) / 2])
    for sx in (-1, 1):
        for sy in (-1, 1):
            inset = table_rot @ (table_half * [sx, sy, 0] - [sx * 0.08, sy * 0.08, 0])
            centre = table_centre + inset + [0.0, 0.0, -0.015 - leg[2]]
            boxes.append((*ray_box(eye, dirs, centre, table_rot, leg), TABLE_SIDE))
    clutter = []  # (index among the hit candidates, albedo RGB)
    for k in range(rng.integers(1, 3)):
        half = np.array([rng.uniform(0.03, 0.10), rng.uniform(0.02, 0.08),
                         rng.uniform(0.025, 0.125)])
        reach = np.hypot(half[0], half[1])  # footprint radius: keeps any yaw on the table
        u = np.clip((-1) ** k * rng.uniform(0.15, 0.35), reach - table_half[0],
                    table_half[0] - reach)
        v = np.clip(y_centre - table_centre[1] + rng.uniform(-0.15, 0.15),
                    reach - table_half[1], table_half[1] - reach)
        centre = table_centre + table_rot @ [u, v, 0.0] + [0.0, 0.0, 0.015 + half[2]]
        rot = table_rot @ _yaw(rng.uniform(0, np.pi))
        clutter.append((len(boxes) + 2, rng.uniform(0.15, 0.9, 3)))
        boxes.append((*ray_box(eye, dirs, centre, rot, half), CLUTTER))

    floor_t = ray_plane(eye, dirs, np.array([0.0, 0.0, 1.0]), table_h)
    wall_t = ray_plane(eye, dirs, np.array([0.0, -1.0, 0.0]), wall_y)
    candidates = [floor_t, wall_t] + [b[0] for b in boxes]
    t_all = np.stack(candidates)
    nearest = np.argmin(t_all, axis=0)
    t = np.take_along_axis(t_all, nearest[None], axis=0)[0]
    hit = np.isfinite(t)

    # the table top box also returns its edges; only its upward face is the support plane
    point = eye + dirs * np.where(hit, t, 0.0)[..., None]
    label_of = np.array([FLOOR, WALL] + [b[2] for b in boxes], dtype=np.uint8)
    labels = np.where(hit, label_of[nearest], NOTHING).astype(np.uint8)
    on_top = (labels == TABLE_TOP) & (n_top[..., 2] > 0.5)
    labels[(labels == TABLE_TOP) & ~on_top] = TABLE_SIDE

    normals = np.zeros_like(dirs)
    normals[nearest == 0] = [0.0, 0.0, 1.0]
    normals[nearest == 1] = [0.0, -1.0, 0.0]
    for i, b in enumerate(boxes):
        normals[nearest == i + 2] = b[1][nearest == i + 2]

    local = (point - table_centre) @ table_rot
    albedo = np.full(dirs.shape, 0.8)
    albedo[labels == FLOOR] = _tiles(point[..., 0], point[..., 1], rng)[labels == FLOOR]
    albedo[labels == WALL] = rng.uniform(0.7, 0.95) * rng.uniform([0.9, 0.9, 0.85], 1.0)
    wood = _wood(local[..., 0], local[..., 1], rng)
    albedo[on_top] = wood[on_top]
    albedo[labels == TABLE_SIDE] = wood[labels == TABLE_SIDE] * 0.5
    for index, colour in clutter:
        albedo[nearest == index] = colour

    light = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.8, -0.2), 1.0])
    light /= np.linalg.norm(light)
    shade = 0.45 + 0.55 * np.clip(normals @ light, 0.0, 1.0)
    colour = albedo * shade[..., None]
    colour += rng.normal(0.0, 0.01, colour.shape)  # sensor noise; small so the PNG stays small
    colour = np.where(hit[..., None], colour, 0.0)
    color = np.clip(np.round(colour * 255), 0, 255).astype(np.uint8)

    depth_mm = np.round(np.where(hit, t, 0.0) * 1000.0)
    depth = np.where(depth_mm <= _MAX_DEPTH_MM, depth_mm, 0).astype(np.uint16)

    # table plane z_w = 0 in the camera frame: n_c = R_cw e_z, d = -n_c . (R_cw (0 - eye))
    r_cw = r_wc.T
    normal = r_cw @ np.array([0.0, 0.0, 1.0])
    offset = float(normal @ (r_cw @ eye))
    corners_w = np.array([table_centre + table_rot @ (table_half * [sx, sy, 1.0])
                          for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    plane = {
        "normal": normal.tolist(),
        "offset": offset,
        "equation": "normal . X + offset = 0, X in the camera frame (OpenCV, metres); "
                    "normal points up, out of the table top",
        "table_corners_camera": ((corners_w - eye) @ r_wc).tolist(),
        "camera_height_m": float(cam_h),
        "camera_pitch_deg": float(np.rad2deg(pitch)),
    }
    intrinsics = {
        "width": int(width), "height": int(height), "fx": float(fx), "fy": float(fy),
        "cx": float(cx), "cy": float(cy), "depth_unit_m": 0.001, "depth_invalid_value": 0,
        "note": "synthetic tabletop frame from kgdata.synth.background (pinhole, no "
                "distortion); depth uint16 millimetres along the optical axis, 0 = no depth",
    }
    return Background(color, depth, intrinsics, plane, labels)

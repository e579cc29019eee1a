"""RGB-D backgrounds: loading, fitting to the output size, the table plane and its support.

A background folder holds ``intrinsics.json`` (top-level ``fx fy cx cy width height``, optional
``depth_unit_m`` (default 0.001) and ``depth_invalid_value`` (int or list; 0 is always
invalid)) and colour/depth pairs named ``color.<ext>`` + ``depth.png``, or
``<stem>-color.<ext>`` + ``<stem>-depth.png``, or ``<stem>.color.<ext>`` + ``<stem>.depth.png``.
Depth is a single-channel uint16 PNG registered to the colour image.

Candidate planes are the ``candidates`` largest RANSAC planes (:func:`ransac_plane`, drawn
from the caller's generator, refined by least squares on their inliers) with a connected
support region of ``min_inliers`` pixels, not seen more obliquely than ``max_view_deg``; the
table is the one nearest the camera
among those parallel to the largest with a quarter of its support (a table top above the
floor, not the flat top of a box on the table; parallel planes within 3 cm are slices of one
surface and ignored). A camera frame has no
gravity direction, so a wall facing the camera could pass: backgrounds are expected to be
tabletop frames. Background points standing above the table (``clutter_height_m``) are real
objects: they occupy it.
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from kgdata.color import LUMA, to_linear
from kgdata.config import PlaneConfig
from kgdata.errors import InputError
from kgdata.geometry import fit_plane
from kgdata.render.camera import Intrinsics, backproject

#: Parallel planes nearer than this (m) are slices of one surface (a warped or noisy table).
_SLICE_M = 0.03
#: A plane above the largest one is the table only with this share of its support (not the
#: flat top of an object standing on it).
_TABLE_SHARE = 0.25
#: RANSAC hypotheses scored together (bounds the (points, batch) distance matrix).
_RANSAC_BATCH = 64
#: RANSAC stops once missing a plane with more inliers than the best one is this unlikely.
_RANSAC_CONFIDENCE = 0.9999
#: Percentile of a frame's linear luminance read as its white level (:func:`white_level`): the
#: brightest surfaces, not single hot pixels.
WHITE_PERCENTILE = 99.9
_COLOR_NAME = re.compile(r"^(?P<stem>.*?)(?P<sep>^|[-_.])?color\.(png|jpg|jpeg)$", re.IGNORECASE)


@dataclass(frozen=True)
class BackgroundSource:
    """Where one background frame comes from (cheap to pickle)."""

    key: str
    color: Path
    depth: Path
    intrinsics: Path


@dataclass
class Background:
    """A background fitted to the output size.

    Attributes
    ----------
    color
        (H, W, 3) uint8 RGB.
    depth
        (H, W) float32 metres, 0 = no depth.
    intrinsics
        Of the fitted image.
    """

    key: str
    color: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics


@functools.lru_cache(maxsize=64)
def _plane_frame(normal: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Plane.frame` of a plane with this normal and its x and z columns (read-only)."""
    up = np.asarray(normal)
    seed = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = seed - (seed @ up) * up
    x /= np.linalg.norm(x)
    frame = np.column_stack([x, up, np.cross(x, up)])
    in_plane = frame[:, [0, 2]]
    frame.flags.writeable = in_plane.flags.writeable = False
    return frame, in_plane


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . X + offset = 0`` in the camera frame (m); the normal faces the camera.

    Attributes
    ----------
    normal
        (3,) unit normal pointing up, out of the table (towards the camera: ``offset > 0``).
    offset
        Distance of the camera centre from the plane (m).
    """

    normal: tuple[float, float, float]
    offset: float

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Height above the plane (m) of (..., 3) camera-frame points: (...,)."""
        return points @ np.asarray(self.normal) + self.offset

    def frame(self) -> np.ndarray:
        """(3, 3) rotation whose columns are the plane's x, up (y) and z axes, camera frame.

        Canonical object axes map onto these columns for an upright object with zero yaw.
        Computed once per plane (placement asks for it at every pose it tries); read-only.
        """
        return _plane_frame(tuple(self.normal))[0]

    def to_plane_coords(self, points: np.ndarray) -> np.ndarray:
        """In-plane coordinates (N, 2) (along the frame's x and z axes) of (N, 3) points."""
        _, in_plane = _plane_frame(tuple(self.normal))
        origin = -self.offset * np.asarray(self.normal)
        return (points - origin) @ in_plane

    def to_json(self) -> dict:
        return {"normal": list(self.normal), "offset": self.offset,
                "equation": "normal . X + offset = 0, X in the camera frame (OpenCV, metres); "
                            "normal points up, out of the table top"}


@dataclass
class Support:
    """Where objects may stand.

    Attributes
    ----------
    plane
        The table plane.
    mask
        (H, W) bool support pixels (visible table, holes closed, edges eroded).
    pixels
        (N, 2) int (row, column) of the support pixels, for sampling positions.
    occupied
        (M, 2) float64 plane coordinates of background points standing on the table.
    """

    plane: Plane
    mask: np.ndarray
    pixels: np.ndarray
    occupied: np.ndarray

    @functools.cached_property
    def occupied_tree(self) -> cKDTree:
        """A KD-tree of ``occupied`` (built on first use): the nearest occupied point of each
        placement try."""
        return cKDTree(self.occupied)


def find_backgrounds(folder: Path) -> list[BackgroundSource]:
    """The colour/depth pairs of a background folder, sorted by name.

    Raises
    ------
    InputError
        The folder or its ``intrinsics.json`` is missing, or it holds no colour image.
    A colour image without its depth image is listed; loading it then fails with the reason.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "background folder not found")
    intrinsics = folder / "intrinsics.json"
    if not intrinsics.is_file():
        raise InputError(intrinsics, "missing: a background folder needs intrinsics.json")
    sources = []
    for color in sorted(folder.iterdir()):
        match = _COLOR_NAME.match(color.name)
        if not match or not color.is_file():
            continue
        depth_name = color.name[: match.start(3) - len("color.")] + "depth.png"
        stem = match.group("stem") or ""
        key = f"{folder.name}/{stem}" if stem else folder.name
        sources.append(BackgroundSource(key, color, folder / depth_name, intrinsics))
    if not sources:
        raise InputError(folder, "no colour image (color.png or <stem>-color.png) found")
    return sources


def read_depth_metres(source: BackgroundSource, settings: dict) -> np.ndarray:
    """The depth image of ``source`` in metres: (H, W) float32, 0 where invalid."""
    if not source.depth.is_file():
        raise InputError(source.depth, "no depth image beside the colour image")
    raw = cv2.imread(str(source.depth), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise InputError(source.depth, "cannot be decoded as an image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(source.depth, f"depth must be single-channel uint16, got "
                         f"{raw.dtype} with shape {raw.shape}")
    invalid = settings.get("depth_invalid_value", 0)
    invalid = [invalid] if isinstance(invalid, int | float) else list(invalid)
    valid = ~np.isin(raw, [0, *invalid])
    unit = float(settings.get("depth_unit_m", 0.001))
    return np.where(valid, raw.astype(np.float32) * unit, 0.0).astype(np.float32)


def load_background(source: BackgroundSource, width: int, height: int) -> Background:
    """Read, check and fit one background to ``width x height``.

    Raises
    ------
    InputError
        Unreadable colour or depth, depth of another size than the colour image or the
        intrinsics, no valid depth at all.
    """
    try:
        settings = json.loads(source.intrinsics.read_text("utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(source.intrinsics, f"cannot be read ({exc})") from None
    intrinsics = Intrinsics.from_json(settings, source.intrinsics)
    bgr = cv2.imread(str(source.color), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(source.color, "cannot be decoded as an image")
    depth = read_depth_metres(source, settings)
    if bgr.shape[:2] != depth.shape:
        raise InputError(source.depth, f"depth is {depth.shape[1]}x{depth.shape[0]} but the "
                         f"colour image is {bgr.shape[1]}x{bgr.shape[0]}")
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise InputError(source.depth, f"image is {depth.shape[1]}x{depth.shape[0]} but "
                         f"intrinsics.json says {intrinsics.width}x{intrinsics.height}")
    if not (depth > 0).any():
        raise InputError(source.depth, "no valid depth pixel")
    color, depth, fitted = fit_to_size(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, intrinsics,
                                       width, height)
    return Background(source.key, color, depth, fitted)


def fit_to_size(color: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, width: int,
                height: int) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """Resize (to cover) and centre-crop an RGB-D pair to ``width x height``.

    Parameters
    ----------
    color
        (H, W, 3) uint8; depth: (H, W) float32 metres (nearest-neighbour resampled, so no
        depth is invented across edges).

    Returns
    -------
    The fitted colour (height, width, 3), depth (height, width) and intrinsics.
    """
    fitted, scale, x0, y0 = intrinsics.fitted(width, height)
    if scale != 1.0:
        size = (round(intrinsics.width * scale), round(intrinsics.height * scale))
        color = cv2.resize(color, size, interpolation=cv2.INTER_AREA if scale < 1
                           else cv2.INTER_LINEAR)
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
    color = np.ascontiguousarray(color[y0 : y0 + height, x0 : x0 + width])
    depth = np.ascontiguousarray(depth[y0 : y0 + height, x0 : x0 + width])
    return color, depth, fitted


def white_level(color: np.ndarray) -> float:
    """Where the brightest real surfaces of a frame come out: the ``WHITE_PERCENTILE``
    percentile of its linear luminance, in (0, 1].

    color: (H, W, 3) uint8 RGB. The brightest surfaces of a tabletop frame are white objects,
    paper and walls (in the shared tabletop frames the labelled white mugs and bowls peak
    within a few percent of it): a white object under the frame's light comes out there, not
    at the sensor's 255, so it is the level rendered whites are exposed to
    (:func:`kgdata.render.shading.random_lighting`) and the shoulder of the tone curve
    approaches (:func:`kgdata.render.shading.tone_curve`).
    """
    luminance = to_linear(color.reshape(-1, 3).astype(np.float32) / np.float32(255.0)) @ LUMA
    return float(np.clip(np.percentile(luminance, WHITE_PERCENTILE), 1e-3, 1.0))


def ransac_plane(points: np.ndarray, distance: float, iterations: int,
                 rng: np.random.Generator) -> np.ndarray:
    """Inliers of the plane through three of ``points`` with most points within ``distance``.

    Parameters
    ----------
    points
        (N, 3) float64 camera-frame points (m).
    distance
        Inlier distance (m).
    iterations
        Most hypotheses (planes through three points drawn from ``rng``); drawing stops
        earlier once the best plane's inlier share ``w`` makes a better one unlikely
        (``1 − (1 − w³)^k ≥ _RANSAC_CONFIDENCE`` after ``k`` hypotheses).

    Returns
    -------
    (K,) int64 indices of the best plane's inliers (empty when no three points span a plane).
    """
    n = len(points)
    best_count, best = 0, None
    drawn, needed = 0, iterations
    while drawn < needed:
        batch = min(_RANSAC_BATCH, needed - drawn)
        picks = rng.integers(0, n, (batch, 3))
        a, b, c = points[picks[:, 0]], points[picks[:, 1]], points[picks[:, 2]]
        normal = np.cross(b - a, c - a)
        length = np.linalg.norm(normal, axis=1)
        spans = length > 1e-12
        normal = normal / np.where(spans, length, 1.0)[:, None]
        offset = -(normal * a).sum(axis=1)
        counts = (np.abs(points @ normal.T + offset) < distance).sum(axis=0)
        counts[~spans] = 0
        top = int(np.argmax(counts))
        if counts[top] > best_count:
            best_count, best = int(counts[top]), (normal[top], offset[top])
        drawn += batch
        share = best_count / n
        if 0 < share < 1:
            enough = np.log(1.0 - _RANSAC_CONFIDENCE) / np.log1p(-share**3)
            needed = min(iterations, max(drawn, int(np.ceil(enough))))
        elif share == 1:
            break
    if best is None:
        return np.zeros(0, np.int64)
    return np.flatnonzero(np.abs(points @ best[0] + best[1]) < distance)


def support_pixels(points: np.ndarray, plane: Plane, distance: float) -> np.ndarray:
    """(H, W) bool: the largest connected region of pixels within ``distance`` of the plane.

    points: (H, W, 3) back-projected depth (0 where invalid). Small holes are closed and the
    border eroded by a few pixels, so objects are not placed on the table's very edge.
    """
    valid = points[..., 2] > 0
    near = valid & (np.abs(plane.signed_distance(points)) < distance)
    near = cv2.morphologyEx(near.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(near, connectivity=8)
    if count <= 1:
        return np.zeros(valid.shape, bool)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = (labels == largest).astype(np.uint8)
    return cv2.erode(region, np.ones((7, 7), np.uint8)).astype(bool)


def _parallel(a: Plane, b: Plane) -> bool:
    """Whether two planes' normals are within 15 degrees."""
    return float(np.asarray(a.normal) @ np.asarray(b.normal)) > np.cos(np.radians(15.0))


def find_plane(background: Background, config: PlaneConfig,
               rng: np.random.Generator) -> Plane:
    """The table plane of a background.

    Parameters
    ----------
    rng
        Draws the RANSAC hypotheses (the caller's per-unit generator: the same plane for the
        same seed in any process, nothing process-wide is touched).

    Raises
    ------
    InputError
        No candidate plane is usable; the reason lists why each was rejected.
    """
    points = backproject(background.depth, background.intrinsics)
    sparse = points[:: config.stride, :: config.stride].reshape(-1, 3)
    sparse = sparse[sparse[:, 2] > 0]
    reasons, usable = [], []
    for attempt in range(config.candidates):
        if len(sparse) < 3:
            break
        inliers = ransac_plane(sparse, config.distance_m, config.iterations, rng)
        if len(inliers) < 3:
            break
        normal, offset = fit_plane(sparse[inliers])
        plane = Plane(tuple(float(v) for v in normal), offset)
        region = support_pixels(points, plane, config.distance_m)
        if region.sum() < config.min_inliers:
            reasons.append(f"plane {attempt + 1} supports {int(region.sum())} px "
                           f"(min {config.min_inliers})")
        else:
            sight = -points[region].mean(axis=0)
            cosine = np.asarray(plane.normal) @ sight / np.linalg.norm(sight)
            view = float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
            twin = next((q for q, _ in usable if _parallel(q, plane)
                         and abs(q.offset - plane.offset) < _SLICE_M), None)
            if twin is not None:
                reasons.append(f"plane {attempt + 1} is a slice of a larger one")
            elif view <= config.max_view_deg:
                usable.append((plane, int(region.sum())))
            else:
                    reasons.append(f"plane {attempt + 1} is seen at {view:.0f} deg from its "
                               f"normal (max {config.max_view_deg:g})")
        sparse = np.delete(sparse, inliers, axis=0)
    if usable:
        # a table above a floor: the nearest plane parallel (within 15 deg) to the largest
        largest, area = usable[0]
        tables = [p for p, a in usable if _parallel(p, largest) and a >= _TABLE_SHARE * area]
        return min(tables, key=lambda p: p.offset)
    reason = "; ".join(reasons) or "too few depth points"
    raise InputError(background.key, f"no usable table plane: {reason}")


def support_region(background: Background, plane: Plane, config: PlaneConfig) -> Support:
    """Support pixels and the occupancy of real objects standing on the plane."""
    points = backproject(background.depth, background.intrinsics)
    mask = support_pixels(points, plane, config.distance_m)
    height = plane.signed_distance(points)
    low, high = config.clutter_height_m
    clutter = (points[..., 2] > 0) & (height > low) & (height < high)
    occupied = plane.to_plane_coords(points[clutter][::4]) if clutter.any() else np.zeros((0, 2))
    return Support(plane, mask, np.argwhere(mask), occupied)

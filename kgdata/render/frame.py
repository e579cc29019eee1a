"""One frame of a scene: place the objects, settle their visibility, render the passes,
shade, shadow and composite over the background, and build the labels.

A frame depends on the scene's objects and background and on its own generator only: the
placer, the renderer and the background's look carry nothing from one frame to the next (the
renderer's objects are posed anew at the start of every frame), so any frame can be rendered
alone and gives the bytes it gives in a run of the whole scene. Per frame, objects are placed,
the instance pass is checked for visibility (objects under ``min_visible_px`` are moved, up to
``VISIBILITY_ROUNDS`` times, then dropped), then the colour passes run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from kgdata.categories import mug_handle_visible
from kgdata.config import RenderConfig
from kgdata.geometry import transform_points
from kgdata.io.nocs import (
    BACKGROUND_ID,
    SYNSETS,
    UNKNOWN_SYNSET,
    NocsFrame,
    NocsInstance,
    depth_to_mm,
    mask_bbox,
)
from kgdata.mesh.appearance import Appearance
from kgdata.render.background import Background, Support
from kgdata.render.camera import pixel_rays
from kgdata.render.composite import Composite, composite, darkened, nocs_map, visible_ids
from kgdata.render.contact import footprint, object_visibility, table_open_sky
from kgdata.render.noise import kinect_noise
from kgdata.render.placement import ObjectSpec, PlacementError, Placer
from kgdata.render.pool import BackgroundLook, ModelEntry, background_look
from kgdata.render.renderer import SceneRenderer
from kgdata.render.sensor import apply_sensor
from kgdata.render.shading import (
    coverage_fill,
    random_lighting,
    shade,
    table_irradiance,
)
from kgdata.render.shadows import receiver_shadow, shadow_map, visibility

#: Table pixels keeping more of their irradiance than this are left as they are (a darkening
#: under 0.4 %, below half an 8-bit level: the far fringe of the contact occlusion).
KEPT_VISIBLE = 0.996
#: Times the objects under ``min_visible_px`` are moved before they are dropped.
VISIBILITY_ROUNDS = 3
#: Margin (px) of the shading window around the instance pass's objects: anti-aliasing draws
#: only pixels next to one (:func:`~kgdata.render.shading.coverage_fill`), 1 px would do.
WINDOW_MARGIN_PX = 2


@dataclass
class SceneObject:
    """An object of a scene: its model, labels and placement data at metric size."""

    entry: ModelEntry
    spec: ObjectSpec
    size: np.ndarray  # (3,) NOCS-space bbox extents
    body_radius: float | None  # mugs: the body's NOCS radius (beyond it lies the handle)
    appearance: Appearance  # aligned with spec.mesh's faces
    roughness: float
    metallic: float
    model_path: str  # as written in the label: relative to the dataset root


def _bounds(where: np.ndarray) -> tuple[int, int, int, int] | None:
    """(y0, x0, y1, x1) of the True pixels of (H, W) ``where`` (:func:`mask_bbox`), ``None``
    when none."""
    return tuple(mask_bbox(where)) if where.any() else None


def _union(boxes: list[tuple[int, int, int, int]]) -> tuple[int, int, int, int] | None:
    """The box (y0, x0, y1, x1) around ``boxes``, ``None`` when there are none."""
    if not boxes:
        return None
    return (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes),
            max(b[3] for b in boxes))


@dataclass
class _Sparse:
    """An (H, W) float32 image that is 1 but at pixels (``rows``, ``cols``) of ``values``,
    all within ``bounds`` (y0, x0, y1, x1)."""

    bounds: tuple[int, int, int, int]
    rows: np.ndarray
    cols: np.ndarray
    values: np.ndarray

    def crop(self, box: tuple[int, int, int, int]) -> np.ndarray:
        """The image over ``box`` (y0, x0, y1, x1), which holds ``bounds``."""
        out = np.ones((box[2] - box[0], box[3] - box[1]), np.float32)
        out[self.rows - box[0], self.cols - box[1]] = self.values
        return out


def shading_window(ids: np.ndarray) -> tuple[int, int, int, int]:
    """(y0, x0, y1, x1), y1 and x1 exclusive: the window the colour passes cover, the box of
    the instance pass's objects (``ids`` (H, W) > 0, some) grown by ``WINDOW_MARGIN_PX`` and
    clipped to the frame."""
    y0, x0, y1, x1 = mask_bbox(ids > 0)
    h, w = ids.shape
    return (max(y0 - WINDOW_MARGIN_PX, 0), max(x0 - WINDOW_MARGIN_PX, 0),
            min(y1 + WINDOW_MARGIN_PX, h), min(x1 + WINDOW_MARGIN_PX, w))


def settle_visibility(renderer: SceneRenderer, placer: Placer, poses: list, names: list[str],
                      background: Background, min_px: int, rng: np.random.Generator,
                      timings: dict[str, float]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Render the instance pass until every shown object has ``min_px`` visible pixels.

    Objects under the threshold are moved (``VISIBILITY_ROUNDS`` times), then hidden; ``poses``
    is updated in place. Returns the last instance pass (ids, depth) and warnings.
    """
    warnings = []
    for round_ in range(VISIBILITY_ROUNDS + 2):
        clock = time.perf_counter()
        ids, depth = renderer.render_instances()
        shown = visible_ids(ids, depth, background.depth)
        counts = np.bincount(shown.ravel(), minlength=len(poses) + 1)[1:]
        timings["passes"] += time.perf_counter() - clock
        low = [i for i, pose in enumerate(poses) if pose is not None and counts[i] < min_px]
        if not low or round_ == VISIBILITY_ROUNDS + 1:
            return ids, depth, warnings
        clock = time.perf_counter()
        for i in low:
            if round_ < VISIBILITY_ROUNDS:
                poses[i] = placer.place(i, poses, rng)
            else:
                poses[i] = None
                warnings.append(f"{names[i]} dropped: {counts[i]} visible px < {min_px}")
            renderer.set_pose(i, poses[i])
        timings["place"] += time.perf_counter() - clock
    raise AssertionError("unreachable")


def shade_and_composite(renderer: SceneRenderer, background: Background, support: Support,
                        objects: list[SceneObject], poses: list, ids: np.ndarray,
                        depth: np.ndarray, lighting, tints: np.ndarray, config: RenderConfig,
                        look: BackgroundLook, rng: np.random.Generator, timings: dict):
    """Colour passes, shadows, shading, compositing and the sensor look of one frame.

    Returns the :class:`~kgdata.render.composite.Composite` (labels from ``ids``/``depth``).
    """
    clock = time.perf_counter()
    # everything but the table's shadow happens on the objects' pixels and the partly covered
    # ones around them: the colour passes and the shading work on that window of the frame
    window = shading_window(ids)
    box = (slice(window[0], window[2]), slice(window[1], window[3]))
    normals = renderer.render_normals(window)
    albedo = renderer.render_albedo(window)
    shown = [i for i, pose in enumerate(poses) if pose is not None]
    shadow = None
    if config.shadows and shown:
        centers = np.stack([poses[i][:3, :3] @ objects[i].spec.sphere_center + poses[i][:3, 3]
                            for i in shown])
        radii = np.array([objects[i].spec.sphere_radius for i in shown])
        shadow = shadow_map(renderer, lighting.sun[0], centers, radii)
    timings["passes"] += time.perf_counter() - clock
    clock = time.perf_counter()
    k = background.intrinsics
    ids_b, depth_b, backdrop_depth = ids[box], depth[box], background.depth[box]
    rays = pixel_rays(k)[box]
    shown_b = visible_ids(ids_b, depth_b, backdrop_depth) > 0
    if config.antialias:
        alpha = normals[..., 3]
        fill_ids, fill_depth = coverage_fill(ids_b, depth_b, alpha)
    else:
        alpha = np.where(shown_b, 255, 0).astype(np.uint8)
        fill_ids, fill_depth = ids_b, depth_b
    backdrop = background.color
    sun_seen = ambient_seen = None
    on_object = fill_ids > 0
    object_points = rays[on_object] * fill_depth[on_object][:, None]
    visible = np.zeros(ids.shape, bool)
    visible[box] = shown_b
    total, sun = table_irradiance(lighting, support.plane)
    # the share of the table's irradiance each pixel keeps, 1 outside the boxes ``darker``
    # (all of the frame's pixels a contact ring or a sun shadow reaches), and there
    # ``1 − share·(1 − open sky) − sun share·(1 − lit)``
    terms, darker = [], []
    if config.lights.contact > 0 and shown:
        feet = [None] * len(objects)
        for i in shown:
            spec = objects[i].spec
            feet[i] = footprint(transform_points(poses[i], spec.footprint),
                                float(spec.corners[:, 1].max() - spec.bottom), support.plane)
        ambient_seen = np.ones(ids_b.shape, np.float32)
        ambient_seen[on_object] = object_visibility(
            object_points, fill_ids[on_object] - 1, feet,
            support.plane, config.lights.contact)
        share = np.float32(config.lights.contact * lighting.ambient / max(total, 1e-6))
        open_sky = table_open_sky(background.depth, pixel_rays(k), feet, support.plane,
                                  config.plane.distance_m, look.table_grid)
        open_sky[box][shown_b] = 1.0  # object pixels: not the table's
        terms.append((share, open_sky))
        darker.append(_bounds(open_sky != 1.0))
    if shadow is not None:
        radius = np.radians(config.lights.sun_radius_deg)
        sun_seen = np.ones(ids_b.shape, np.float32)
        sun_seen[on_object] = visibility(object_points, shadow, radius)
        # only the receivers whose tiles the map can shadow are computed; the others (and
        # the object pixels: not the table's) see the whole sun
        chosen, values = receiver_shadow(look.receivers, shadow, radius)
        pixels = look.receivers.pixels[chosen]
        in_shade = values < 1.0
        in_shade[visible.ravel()[pixels]] = False
        pixels, values = pixels[in_shade], values[in_shade]
        lit = None
        if len(pixels):
            rows, cols = np.divmod(pixels, ids.shape[1])
            bounds = (int(rows.min()), int(cols.min()), int(rows.max()) + 1,
                      int(cols.max()) + 1)
            lit = _Sparse(bounds, rows, cols, values)
        if sun > 0 and lit is not None:
            terms.append((np.float32(sun / max(total, 1e-6)), lit))
            darker.append(lit.bounds)
    region = _union([d for d in darker if d is not None])
    if region is not None and terms:
        # the irradiance the table keeps (sun shadow, contact occlusion), in linear light
        y0, x0, y1, x1 = region
        kept = np.ones((y1 - y0, x1 - x0), np.float32)
        for weight, term in terms:
            kept -= weight * (1.0 - (term.crop(region) if isinstance(term, _Sparse)
                                     else term[y0:y1, x0:x1]))
        backdrop = darkened(background.color, region, kept, KEPT_VISIBLE)
    rotations = np.stack([np.eye(3) if p is None else p[:3, :3] for p in poses])
    shaded = shade(normals, albedo, fill_ids, fill_depth, rotations, tints,
                   np.array([o.roughness for o in objects]),
                   np.array([o.metallic for o in objects]), lighting, rays, sun_seen,
                   ambient_seen)
    part = composite(backdrop[box], backdrop_depth, shaded, alpha, ids_b, depth_b,
                     fill_ids if config.antialias else None,
                     fill_depth if config.antialias else None)
    frame = Composite(backdrop if backdrop is not background.color else backdrop.copy(),
                      background.depth.astype(np.float32),
                      np.zeros(ids.shape, np.float32), np.zeros(ids.shape, np.uint8))
    for whole, inside in ((frame.color, part.color), (frame.composed_depth, part.composed_depth),
                          (frame.object_depth, part.object_depth), (frame.ids, part.ids)):
        whole[box] = inside
    if config.sensor.enabled:
        region = np.zeros(ids.shape, bool)
        region[box] = alpha > 0
        frame.color = apply_sensor(frame.color, region, config.sensor, look.noise, rng,
                                   look.blur)
    timings["composite"] += time.perf_counter() - clock
    return frame


def render_frame(renderer: SceneRenderer, background: Background, support: Support,
                 objects: list[SceneObject], placer: Placer, config: RenderConfig,
                 rng: np.random.Generator, look: BackgroundLook | None = None,
                 ) -> tuple[NocsFrame, dict[str, float], list[str]]:
    """Place, render and composite one frame (``look``: :func:`background_look`, measured
    here when not given).

    Returns
    -------
    frame
        Colour, depths, mask, NOCS map and instances (ids 1..N in object order).
    timings
        Seconds in ``place``, ``passes`` and ``composite``.
    warnings
        Objects left out for want of room or dropped for visibility.

    Raises
    ------
    PlacementError
        Fewer than ``config.min_objects`` objects could be placed or are visible enough.
    """
    timings = {"place": 0.0, "passes": 0.0, "composite": 0.0}
    clock = time.perf_counter()
    names = [f"{o.entry.category}/{o.entry.model_id}" for o in objects]
    poses, left_out = placer.place_all(rng, names, config.min_objects)
    for index, pose in enumerate(poses):
        renderer.set_pose(index, pose)
    look = look if look is not None else background_look(background, support,
                                                          config.plane.distance_m)
    lighting = random_lighting(rng, support.plane, config.lights, look.table)
    tints = 1.0 + rng.uniform(-config.lights.tint, config.lights.tint, (len(objects), 3))
    timings["place"] += time.perf_counter() - clock
    ids, depth, warnings = settle_visibility(renderer, placer, poses, names, background,
                                             config.min_visible_px, rng, timings)
    warnings = left_out + warnings
    shown_objects = [i for i, pose in enumerate(poses) if pose is not None]
    if len(shown_objects) < config.min_objects:
        raise PlacementError(f"{len(shown_objects)} objects visible by "
                             f"{config.min_visible_px} px, fewer than min_objects = "
                             f"{config.min_objects}")
    frame = shade_and_composite(renderer, background, support, objects, poses, ids, depth,
                                lighting, tints, config, look, rng, timings)
    clock = time.perf_counter()
    srts = [None if pose is None else pose @ np.diag([o.spec.scale] * 3 + [1.0])
            for o, pose in zip(objects, poses, strict=True)]
    coords = nocs_map(frame.ids, depth, srts, background.intrinsics)
    # the labels differ from the background's only on the objects' box
    y0, x0, y1, x1 = _bounds(frame.ids > 0) or (0, 0, 0, 0)
    crop = (slice(y0, y1), slice(x0, x1))
    composed = frame.composed_depth
    if config.depth_noise == "kinect":
        composed = kinect_noise(composed, frame.ids > 0, background.intrinsics.fx, rng)
        composed_mm = depth_to_mm(composed)
    else:
        composed_mm = look.depth_mm.copy()
        composed_mm[crop] = depth_to_mm(composed[crop])
    ids_b = frame.ids[crop]
    object_mm = np.zeros(frame.ids.shape, np.uint16)
    object_mm[crop] = depth_to_mm(np.where(ids_b > 0, composed[crop], 0.0))
    lut = np.full(len(objects) + 1, BACKGROUND_ID, np.uint8)
    lut[[i + 1 for i in shown_objects]] = np.arange(1, len(shown_objects) + 1)
    mask = np.full(frame.ids.shape, BACKGROUND_ID, np.uint8)
    mask[crop] = lut[ids_b]
    mask_b, coords_b = mask[crop], coords[crop]
    instances = []
    for inst_id, index in enumerate(shown_objects, 1):
        obj, where = objects[index], mask_b == inst_id
        handle = None
        if obj.body_radius is not None:
            handle = mug_handle_visible(coords_b[where], obj.body_radius)
        entry = obj.entry
        bbox = [a + b for a, b in zip(mask_bbox(where), (y0, x0, y0, x0), strict=True)]
        instances.append(NocsInstance(
            inst_id=inst_id, class_id=entry.class_id, category=entry.category,
            synset=SYNSETS.get(entry.category, UNKNOWN_SYNSET), model_id=entry.model_id,
            sRT=srts[index], size=obj.size, visible_px=int(where.sum()),
            bbox=bbox, handle_visible=handle, model_path=obj.model_path))
    timings["composite"] += time.perf_counter() - clock
    data = NocsFrame(frame.color, object_mm, composed_mm, mask, coords, instances)
    return data, timings, warnings

"""The render stage: scenes as batch units, frames within them.

A scene is one background and one set of objects (and distractors), with per-instance
materials; each of its frames places the set anew (random positions and yaws), draws new
lights and tints, renders, composites and writes. Scenes run in parallel (one persistent
renderer per worker process); every scene and frame derives its generator from
(seed, "render", key), so the same recipe gives byte-identical files whatever the number of
workers. A scene whose ``scene.json`` records the same input hash is skipped, so a killed run
resumes. Per frame, objects are placed, the instance pass is checked for visibility (objects
under ``min_visible_px`` are moved, up to ``VISIBILITY_ROUNDS`` times, then dropped), then the
colour pass runs.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

import kgdata
from kgdata.categories import NOCS_CATEGORIES
from kgdata.categories import category as lookup_category
from kgdata.config import NormalizeConfig, RenderConfig
from kgdata.errors import ConfigError, InputError
from kgdata.io.atomic import write_bytes, write_json
from kgdata.io.hashing import sha256_file
from kgdata.io.models import list_models, read_model
from kgdata.io.nocs import (
    BACKGROUND_ID,
    SYNSETS,
    UNKNOWN_SYNSET,
    NocsFrame,
    NocsInstance,
    depth_to_mm,
    encode_frame,
    encode_png,
    mask_bbox,
    write_frame,
    write_scene_camera,
)
from kgdata.mesh.appearance import Appearance, Material
from kgdata.mesh.normalize import normalize_dataset
from kgdata.pipeline.batch import UnitResult, run_batch
from kgdata.render.background import (
    Background,
    BackgroundSource,
    Plane,
    Support,
    find_backgrounds,
    find_plane,
    load_background,
    support_region,
)
from kgdata.render.camera import pixel_rays
from kgdata.render.composite import composite, nocs_map, visible_ids
from kgdata.render.materials import surface_finish
from kgdata.render.noise import kinect_noise
from kgdata.render.placement import ObjectSpec, PlacementError, Placer, object_spec
from kgdata.render.renderer import SceneRenderer
from kgdata.render.sensor import apply_sensor, noise_level
from kgdata.render.shading import (
    coverage_fill,
    random_lighting,
    shade,
    table_irradiance,
    table_statistics,
)
from kgdata.render.shadows import shadow_map, visibility
from kgdata.render.sheet import annotate, contact_sheet, frame_panel
from kgdata.seeding import unit_rng
from kgdata.synth.textures import procedural_appearance

STAGE = "render"
SCENE_RECORD = "scene.json"
#: Times the objects under ``min_visible_px`` are moved before they are dropped.
VISIBILITY_ROUNDS = 3
#: Handle pixels needed for a mug's handle to count as visible.
HANDLE_MIN_PX = 10


@dataclass(frozen=True)
class ModelEntry:
    """A model of the pool: its folder and the labels it gets."""

    path: Path
    category: str
    class_id: int
    model_id: str


@dataclass(frozen=True)
class BackgroundEntry:
    """A usable background and its table plane (found once, before the scenes)."""

    source: BackgroundSource
    plane: Plane


@dataclass(frozen=True)
class SceneUnit:
    """One scene to render."""

    index: int
    frames: tuple[int, ...]
    backgrounds: tuple[BackgroundEntry, ...]
    objects: tuple[ModelEntry, ...]
    distractors: tuple[ModelEntry, ...]
    out_dir: Path
    config: RenderConfig
    input_hash: str


@dataclass
class SceneObject:
    """An object of a scene: its model, labels and placement data at metric size."""

    entry: ModelEntry
    spec: ObjectSpec
    size: np.ndarray  # (3,) NOCS-space bbox extents
    handle_x: float | None  # mugs: NOCS x beyond which a point belongs to the handle
    appearance: Appearance  # aligned with spec.mesh's faces
    roughness: float
    metallic: float
    model_path: str  # as written in the label: relative to the dataset root


# --- per-worker caches ----------------------------------------------------------------------

@functools.lru_cache(maxsize=4)
def worker_renderer(width: int, height: int) -> SceneRenderer:
    """The renderer of this process for an output size (created once, reused)."""
    return SceneRenderer(width, height)


@functools.lru_cache(maxsize=64)
def cached_model(path: str) -> tuple[trimesh.Trimesh, np.ndarray, float]:
    """NOCS mesh, (2, 3) bbox (max, min) and metric diagonal of a model folder."""
    record = read_model(Path(path))
    return record.mesh(), record.bbox, record.metric_diagonal


@functools.lru_cache(maxsize=16)
def cached_appearance(path: str) -> Appearance:
    """The appearance of a model folder (textures decoded once per worker)."""
    return read_model(Path(path)).appearance()


def object_appearance(entry: ModelEntry, mesh: trimesh.Trimesh, config: RenderConfig,
                      rng: np.random.Generator) -> tuple[Appearance, float, float]:
    """The appearance an object is drawn with (``config.textures``), its roughness and
    metallic share."""
    if config.textures == "flat":
        roughness = float(rng.uniform(0.3, 1.0))
        flat = Material("flat", np.append(rng.uniform(0.1, 0.95, 3), 1.0), roughness=roughness)
        return Appearance([flat], np.zeros(len(mesh.faces), np.int32)), roughness, 0.0
    appearance = cached_appearance(str(entry.path)) if config.textures == "source" else None
    if appearance is None or appearance.kind == "none":
        appearance = procedural_appearance(mesh.vertices, mesh.faces, entry.category, rng)
    roughness, metallic = surface_finish(mesh, appearance)
    return appearance, roughness, metallic


# --- one frame ------------------------------------------------------------------------------

def scene_object(entry: ModelEntry, config: RenderConfig, rng: np.random.Generator,
                 out_dir: Path) -> SceneObject:
    """Load a model and size it (its own metric size, or the category's, with jitter)."""
    mesh, bbox, diagonal = cached_model(str(entry.path))
    known = lookup_category(entry.category)
    scale = known.typical_diagonal if config.size == "category" and known else diagonal
    if config.size_jitter > 0:
        scale *= 1.0 + rng.uniform(-config.size_jitter, config.size_jitter)
    handle_x = None
    if entry.category == "mug":  # the handle points to +x, beyond the body's radius (|z| max)
        handle_x = float(np.abs(np.asarray(mesh.vertices)[:, 2]).max()) + 0.02
    appearance, roughness, metallic = object_appearance(entry, mesh, config, rng)
    return SceneObject(entry, object_spec(mesh, scale), bbox[0] - bbox[1], handle_x,
                       appearance, roughness, metallic, os.path.relpath(entry.path, out_dir))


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


@dataclass
class BackgroundLook:
    """What the colour pipeline measures of a background once per scene."""

    table: tuple[float, np.ndarray]  # table luminance and white balance
    noise: float  # sensor noise sigma (8-bit levels)
    pixels: np.ndarray | None = None  # (N,) flat indices of the pixels with depth
    points: np.ndarray | None = None  # (N, 3) float32 their camera-frame points (m)


def background_look(background: Background, support: Support) -> BackgroundLook:
    """Table statistics, noise level and back-projected points of a background
    (:mod:`kgdata.render.shading`, :mod:`kgdata.render.sensor`, shadow receivers)."""
    pixels = np.flatnonzero(background.depth.ravel() > 0)
    points = (pixel_rays(background.intrinsics).reshape(-1, 3)[pixels]
              * background.depth.ravel()[pixels][:, None]).astype(np.float32)
    return BackgroundLook(table_statistics(background.color, support.mask),
                          noise_level(background.color, support.mask), pixels, points)


def shade_and_composite(renderer: SceneRenderer, background: Background, support: Support,
                        objects: list[SceneObject], poses: list, ids: np.ndarray,
                        depth: np.ndarray, lighting, tints: np.ndarray, config: RenderConfig,
                        look: BackgroundLook, rng: np.random.Generator, timings: dict):
    """Colour passes, shadows, shading, compositing and the sensor look of one frame.

    Returns the :class:`~kgdata.render.composite.Composite` (labels from ``ids``/``depth``).
    """
    clock = time.perf_counter()
    normals = renderer.render_normals()
    albedo = renderer.render_albedo()
    shown = [i for i, pose in enumerate(poses) if pose is not None]
    shadow = None
    if config.shadows and shown:
        centers = np.stack([poses[i][:3, :3] @ objects[i].spec.mesh.bounding_sphere.center
                            + poses[i][:3, 3] for i in shown])
        radii = np.array([objects[i].spec.mesh.bounding_sphere.primitive.radius for i in shown])
        shadow = shadow_map(renderer, lighting.sun[0], centers, radii)
    timings["passes"] += time.perf_counter() - clock
    clock = time.perf_counter()
    k = background.intrinsics
    visible = visible_ids(ids, depth, background.depth) > 0
    if config.antialias:
        alpha = normals[..., 3]
        fill_ids, fill_depth = coverage_fill(ids, depth, alpha)
    else:
        alpha = np.where(visible, 255, 0).astype(np.uint8)
        fill_ids, fill_depth = ids, depth
    backdrop = background.color
    sun_seen = None
    if shadow is not None:
        radius = np.radians(config.lights.sun_radius_deg)
        sun_seen = np.ones(ids.shape, np.float32)
        on_object = fill_ids > 0
        sun_seen[on_object] = visibility(
            pixel_rays(k)[on_object] * fill_depth[on_object][:, None], shadow, radius)
        lit = np.ones(ids.size, np.float32)
        if look.points is not None:
            lit[look.pixels] = visibility(look.points, shadow, radius)
            lit = lit.reshape(ids.shape)
            lit[visible] = 1.0  # object pixels: not the table's
        else:
            lit = lit.reshape(ids.shape)
            table = (~visible) & (background.depth > 0)
            lit[table] = visibility(pixel_rays(k)[table] * background.depth[table][:, None],
                                    shadow, radius)
        total, sun = table_irradiance(lighting, support.plane)
        dark = lit < 1
        if sun > 0 and dark.any():
            ratio = 1.0 - (sun / max(total, 1e-6)) * (1.0 - lit[dark])
            backdrop = background.color.copy()
            backdrop[dark] = np.clip(np.round(background.color[dark] * ratio[:, None]), 0, 255
                                     ).astype(np.uint8)
    rotations = np.stack([np.eye(3) if p is None else p[:3, :3] for p in poses])
    shaded = shade(normals, albedo, fill_ids, fill_depth, rotations, tints,
                   np.array([o.roughness for o in objects]),
                   np.array([o.metallic for o in objects]), lighting, k, sun_seen)
    frame = composite(backdrop, background.depth, shaded, alpha, ids, depth,
                      fill_ids if config.antialias else None,
                      fill_depth if config.antialias else None)
    if config.sensor.enabled:
        frame.color = apply_sensor(frame.color, alpha > 0, config.sensor, look.noise, rng)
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
        Objects dropped for visibility.

    Raises
    ------
    PlacementError
        An object could not be placed, or no object is visible enough.
    """
    timings = {"place": 0.0, "passes": 0.0, "composite": 0.0}
    clock = time.perf_counter()
    names = [f"{o.entry.category}/{o.entry.model_id}" for o in objects]
    poses: list[np.ndarray | None] = list(placer.place_all(rng, names))
    for index, pose in enumerate(poses):
        renderer.set_pose(index, pose)
    look = look if look is not None else background_look(background, support)
    lighting = random_lighting(rng, support.plane, config.lights, look.table)
    tints = 1.0 + rng.uniform(-config.lights.tint, config.lights.tint, (len(objects), 3))
    timings["place"] += time.perf_counter() - clock
    ids, depth, warnings = settle_visibility(renderer, placer, poses, names, background,
                                             config.min_visible_px, rng, timings)
    shown_objects = [i for i, pose in enumerate(poses) if pose is not None]
    if not shown_objects:
        raise PlacementError(f"no object is visible by {config.min_visible_px} px")
    frame = shade_and_composite(renderer, background, support, objects, poses, ids, depth,
                                lighting, tints, config, look, rng, timings)
    clock = time.perf_counter()
    srts = [None if pose is None else pose @ np.diag([o.spec.scale] * 3 + [1.0])
            for o, pose in zip(objects, poses, strict=True)]
    coords = nocs_map(frame.ids, depth, srts, background.intrinsics)
    composed = frame.composed_depth
    if config.depth_noise == "kinect":
        composed = kinect_noise(composed, frame.ids > 0, background.intrinsics.fx, rng)
    object_depth = np.where(frame.ids > 0, composed, 0.0)
    lut = np.full(len(objects) + 1, BACKGROUND_ID, np.uint8)
    lut[[i + 1 for i in shown_objects]] = np.arange(1, len(shown_objects) + 1)
    mask = lut[frame.ids]
    instances = []
    for inst_id, index in enumerate(shown_objects, 1):
        obj, where = objects[index], mask == inst_id
        handle = None
        if obj.handle_x is not None:
            handle = bool((coords[where][:, 0] > obj.handle_x).sum() >= HANDLE_MIN_PX)
        entry = obj.entry
        instances.append(NocsInstance(
            inst_id=inst_id, class_id=entry.class_id, category=entry.category,
            synset=SYNSETS.get(entry.category, UNKNOWN_SYNSET), model_id=entry.model_id,
            sRT=srts[index], size=obj.size, visible_px=int(where.sum()),
            bbox=mask_bbox(where), handle_visible=handle, model_path=obj.model_path))
    timings["composite"] += time.perf_counter() - clock
    data = NocsFrame(frame.color, depth_to_mm(object_depth), depth_to_mm(composed), mask, coords,
                     instances)
    return data, timings, warnings


# --- one scene ------------------------------------------------------------------------------

def read_scene_record(scene_dir: Path) -> dict | None:
    """The ``scene.json`` of a finished scene, or ``None``."""
    try:
        return json.loads((scene_dir / SCENE_RECORD).read_text("utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def choose(pool: tuple[ModelEntry, ...], count: int, rng: np.random.Generator,
           ) -> list[ModelEntry]:
    """``count`` entries of ``pool`` (without repetition while the pool allows)."""
    if count == 0:
        return []
    picks = rng.choice(len(pool), size=count, replace=len(pool) < count)
    return [pool[int(i)] for i in picks]


def render_scene(unit: SceneUnit) -> UnitResult:
    """Render and write one scene folder, or skip it when it is up to date."""
    key = f"{unit.index:05d}"
    scene_dir = unit.out_dir / key
    record = read_scene_record(scene_dir)
    if record is not None and record.get("input_hash") == unit.input_hash:
        return UnitResult(key, "skipped", warnings=record.get("warnings", []))
    (scene_dir / SCENE_RECORD).unlink(missing_ok=True)
    config = unit.config
    timings = {"background": 0.0, "setup": 0.0, "place": 0.0, "passes": 0.0,
               "composite": 0.0, "encode": 0.0, "write": 0.0}
    clock = time.perf_counter()
    rng = unit_rng(config.seed, STAGE, f"scene/{unit.index}")
    chosen = unit.backgrounds[int(rng.integers(len(unit.backgrounds)))]
    background = load_background(chosen.source, config.width, config.height)
    support = support_region(background, chosen.plane, config.plane)
    timings["background"] = time.perf_counter() - clock

    clock = time.perf_counter()
    entries = choose(unit.objects, config.objects, rng)
    entries += [ModelEntry(e.path, e.category, 0, e.model_id)
                for e in choose(unit.distractors, config.distractors, rng)]
    objects = [scene_object(entry, config, rng, unit.out_dir) for entry in entries]
    renderer = worker_renderer(config.width, config.height)
    renderer.set_intrinsics(background.intrinsics)
    renderer.set_objects([o.spec.mesh for o in objects], [o.appearance for o in objects])
    look = background_look(background, support)
    placer = Placer([o.spec for o in objects], support, background.intrinsics,
                    config.placement_tries)
    write_scene_camera(scene_dir, {**background.intrinsics.to_json(),
                                   "background": {"key": chosen.source.key,
                                                  "color": str(chosen.source.color),
                                                  "depth": str(chosen.source.depth)},
                                   "plane": chosen.plane.to_json()})
    timings["setup"] = time.perf_counter() - clock

    warnings, skipped, written, sheet, titles = [], {}, [], [], []
    for frame in unit.frames:
        name = f"{key}/{frame:04d}"
        frame_rng = unit_rng(config.seed, STAGE, name)
        try:
            data, frame_timings, frame_warnings = render_frame(
                renderer, background, support, objects, placer, config, frame_rng, look)
        except PlacementError as exc:
            skipped[name] = str(exc)
            continue
        for step, seconds in frame_timings.items():
            timings[step] += seconds
        warnings += [f"{name}: {w}" for w in frame_warnings]
        clock = time.perf_counter()
        encoded = encode_frame(data)
        timings["encode"] += time.perf_counter() - clock
        clock = time.perf_counter()
        write_frame(scene_dir, frame, data, encoded)
        timings["write"] += time.perf_counter() - clock
        written.append(frame)
        if config.contact_sheet:
            sheet.append(frame_panel(annotate(data.color, data.instances,
                                              background.intrinsics), data.mask, data.coord))
            titles.append(f"{frame:04d}: {len(data.instances)} objects")
    if not written:
        first = next(iter(skipped.values()))
        return UnitResult(key, "failed", path=str(scene_dir),
                          reason=f"every frame skipped: {first}", info={"skipped": skipped})
    if sheet:
        image = cv2.cvtColor(contact_sheet(sheet, titles, columns=2, thumb_width=720),
                             cv2.COLOR_RGB2BGR)
        write_bytes(scene_dir / "contact_sheet.png", encode_png(image))
    warnings += [f"{name} skipped: {reason}" for name, reason in skipped.items()]
    write_json(scene_dir / SCENE_RECORD, {
        "input_hash": unit.input_hash, "background": chosen.source.key,
        "frames": [f"{f:04d}" for f in written], "skipped": skipped, "warnings": warnings,
        "timings": {k: round(v, 4) for k, v in timings.items()},
        "kgdata_version": kgdata.__version__})
    return UnitResult(key, "done", warnings=warnings,
                      info={"timings": timings, "frames": len(written), "skipped": skipped})


# --- the dataset ----------------------------------------------------------------------------

def resolve_models(config: RenderConfig, out_dir: Path, workers: int | None,
                   ) -> tuple[list[Path], list[dict]]:
    """Normalised model folders of the recipe, normalising raw mesh folders into
    ``<out>/models/<folder name>`` first (unchanged instances are skipped on rerun).

    Returns the model folders and the instances that failed to normalise.
    """
    folders, failed = [], []
    for folder in config.models:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(folder, "model folder not found")
        found = list_models(folder)
        if not found:
            cache = out_dir / "models" / folder.name
            report = normalize_dataset(folder, cache, NormalizeConfig(seed=config.seed),
                                       workers=workers)
            failed += report["failed"]
            found = list_models(cache)
        if not found:
            raise InputError(folder, "holds neither normalised models nor meshes that "
                             "normalise")
        folders += found
    return folders, failed


def model_pool(folders: list[Path], config: RenderConfig,
               ) -> tuple[tuple[ModelEntry, ...], tuple[ModelEntry, ...]]:
    """Split model folders into labelled objects and distractors (class 0)."""
    wanted = set(config.categories or [c.name for c in NOCS_CATEGORIES])
    objects, distractors = [], []
    for folder in folders:
        meta = read_model(folder).meta
        category, class_id = meta["category"], int(meta.get("class_id", 0))
        model_id = "_".join(folder.name.split())  # meta.txt fields are space-separated
        entry = ModelEntry(folder, category, class_id, model_id)
        if category in config.distractor_categories or class_id == 0:
            distractors.append(ModelEntry(folder, category, 0, model_id))
        elif category in wanted:
            objects.append(entry)
    if not objects:
        raise InputError(config.models[0], f"no model of the categories {sorted(wanted)}")
    if config.distractors and not distractors:
        raise ConfigError(f"distractors = {config.distractors} but no distractor model (give "
                          "distractor_categories or models outside the NOCS categories)")
    return tuple(objects), tuple(distractors)


def prepare_backgrounds(config: RenderConfig) -> tuple[list[BackgroundEntry], dict[str, str]]:
    """Load every background and find its table; unusable ones are returned with the reason."""
    usable, skipped = [], {}
    for folder in config.backgrounds:
        try:
            sources = find_backgrounds(Path(folder))
        except InputError as exc:
            skipped[str(folder)] = str(exc)
            continue
        for source in sources:
            try:
                background = load_background(source, config.width, config.height)
                seed = int(unit_rng(config.seed, STAGE, f"plane/{source.key}").integers(2**31))
                usable.append(BackgroundEntry(source, find_plane(background, config.plane, seed)))
            except InputError as exc:
                skipped[source.key] = str(exc)
    if not usable:
        detail = "; ".join(f"{k}: {v}" for k, v in skipped.items())
        raise InputError(config.backgrounds[0], f"no usable background ({detail})")
    return usable, skipped


def _file_digest(path: Path) -> str:
    return sha256_file(path) if path.is_file() else "missing"


def base_hash(config: RenderConfig, objects, distractors, backgrounds) -> hashlib._Hash:
    """Digest of everything every scene depends on (options, model and background bytes)."""
    payload = {
        "version": kgdata.__version__,
        "options": config.fingerprint(),
        "models": [[str(e.path), e.class_id, _file_digest(e.path / "meta.json")]
                   for e in (*objects, *distractors)],
        "backgrounds": [[b.source.key, _file_digest(b.source.color),
                         _file_digest(b.source.depth), b.plane.to_json()] for b in backgrounds],
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode())


def render_dataset(config: RenderConfig, out_dir: Path, workers: int | None = None,
                   strict: bool = False, on_start=None, on_result=None) -> dict:
    """Render ``config.frames`` frames into ``out_dir`` and write ``report.json``.

    Parameters
    ----------
    on_start
        Called with the number of scenes before they start (for progress bars).
    on_result
        Called with each scene's :class:`~kgdata.pipeline.batch.UnitResult`.

    Returns
    -------
    The report: counts of scenes, frames written and skipped (with reasons), backgrounds
    skipped (with reasons), models that failed to normalise, timings.
    """
    out_dir = Path(out_dir)
    start = time.perf_counter()
    folders, models_failed = resolve_models(config, out_dir, workers)
    objects, distractors = model_pool(folders, config)
    backgrounds, backgrounds_skipped = prepare_backgrounds(config)
    digest = base_hash(config, objects, distractors, backgrounds)
    count = math.ceil(config.frames / config.frames_per_scene)
    units = []
    for index in range(count):
        frames = tuple(range(min(config.frames_per_scene,
                                 config.frames - index * config.frames_per_scene)))
        scene_digest = digest.copy()
        scene_digest.update(json.dumps([index, frames]).encode())
        units.append((f"{index:05d}", SceneUnit(index, frames, tuple(backgrounds), objects,
                                                distractors, out_dir, config,
                                                scene_digest.hexdigest())))
    if on_start is not None:
        on_start(len(units))
    results = run_batch(render_scene, units, workers=workers, strict=strict, on_result=on_result)
    report = build_report(results, config, time.perf_counter() - start, backgrounds_skipped,
                          models_failed, len(objects), len(distractors))
    if config.layout_warnings():
        report["warnings"]["layout"] = config.layout_warnings()
    write_json(out_dir / "report.json", report)
    return report


def build_report(results: list[UnitResult], config: RenderConfig, seconds: float,
                 backgrounds_skipped: dict, models_failed: list, objects: int,
                 distractors: int) -> dict:
    """The ``report.json`` content of a render run."""
    totals: dict[str, float] = {}
    for r in results:
        for step, value in r.info.get("timings", {}).items():
            totals[step] = totals.get(step, 0.0) + value
    skipped_frames = {}
    for r in results:
        skipped_frames.update(r.info.get("skipped", {}))
    return {
        "stage": STAGE,
        "options": config.model_dump(mode="json"),
        "kgdata_version": kgdata.__version__,
        "counts": {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")},
        "frames_written": sum(r.info.get("frames", 0) for r in results),
        "frames_skipped": skipped_frames,
        "done": [r.key for r in results if r.status == "done"],
        "skipped": [r.key for r in results if r.status == "skipped"],
        "failed": [{"key": r.key, "path": r.path, "reason": r.reason} for r in results
                   if r.status == "failed"],
        "warnings": {r.key: r.warnings for r in results if r.warnings},
        "backgrounds_skipped": backgrounds_skipped,
        "models": {"objects": objects, "distractors": distractors,
                   "failed_to_normalise": models_failed},
        "seconds": round(seconds, 3),
        "timings": {k: round(v, 4) for k, v in totals.items()},
    }

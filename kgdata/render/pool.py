"""What the scenes of a render draw from: the model pool, the prepared backgrounds, and the
per-process caches (one renderer per output size, decoded meshes and appearances).

The caches live once per worker process: a scene reuses the renderer, meshes and textures the
scenes before it in the same process loaded; nothing in them depends on which scene or frame
used them first (they hold file contents and an OpenGL context, never per-frame state).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from kgdata.categories import NOCS_CATEGORIES
from kgdata.config import PlaneConfig, RenderConfig
from kgdata.errors import ConfigError, InputError
from kgdata.io.models import read_model
from kgdata.io.nocs import depth_to_mm
from kgdata.mesh.appearance import Appearance
from kgdata.render.background import (
    Background,
    BackgroundSource,
    Plane,
    Support,
    load_background,
    support_region,
)
from kgdata.render.camera import pixel_rays
from kgdata.render.contact import TableGrid, table_grid
from kgdata.render.placement import ObjectSpec, object_spec
from kgdata.render.renderer import SceneRenderer
from kgdata.render.sensor import blur_level, noise_level
from kgdata.render.shading import TableStatistics, table_statistics
from kgdata.render.shadows import Receivers, tile_receivers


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


@dataclass
class BackgroundLook:
    """What the colour pipeline measures of a background once per scene."""

    table: TableStatistics
    noise: float  # sensor noise sigma (8-bit levels)
    blur: float  # edge blur of the frame (px, sensor.blur_level)
    receivers: Receivers  # the pixels with depth as shadow receivers
    table_grid: TableGrid  # the table's points for the contact occlusion
    depth_mm: np.ndarray  # the background's depth as the frames write it (mm)


def background_look(background: Background, support: Support,
                    tolerance: float) -> BackgroundLook:
    """Table statistics, noise level and back-projected points of a background
    (:mod:`kgdata.render.shading`, :mod:`kgdata.render.sensor`, shadow receivers), and the
    table's points of the contact occlusion within the plane ``tolerance`` (m,
    ``PlaneConfig.distance_m``; :func:`kgdata.render.contact.table_grid`)."""
    pixels = np.flatnonzero(background.depth.ravel() > 0)
    rays = pixel_rays(background.intrinsics)
    points = (rays.reshape(-1, 3)[pixels]
              * background.depth.ravel()[pixels][:, None]).astype(np.float32)
    grid = table_grid(background.depth, rays, support.plane, tolerance)
    return BackgroundLook(table_statistics(background.color, support.mask),
                          noise_level(background.color, support.mask),
                          blur_level(background.color, np.ones(support.mask.shape, bool)),
                          tile_receivers(pixels, points, background.depth.shape), grid,
                          depth_to_mm(background.depth.astype(np.float32)))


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


@functools.lru_cache(maxsize=24)
def cached_appearance(path: str) -> tuple[Appearance, bool]:
    """The appearance of a model folder (textures decoded once per worker) and whether it is
    unknown: as its ``meta.json`` records, or as its files show (:attr:`Appearance.kind`; a
    model normalised before the record existed). 24 kept: the samples' 18 fit (16 did not,
    and scenes evicted each other's), and a worker's memory stays bounded with scanned
    models' textures of tens of MB each."""
    record = read_model(Path(path))
    appearance = record.appearance()
    recorded = record.meta.get("appearance", {}).get("kind")
    return appearance, "unknown" in (recorded, appearance.kind)


@functools.lru_cache(maxsize=64)
def cached_spec(path: str, scale: float) -> ObjectSpec:
    """Placement data of a model folder's mesh at metric ``scale`` (:func:`object_spec`)."""
    return object_spec(cached_model(path)[0], scale)


@functools.lru_cache(maxsize=8)
def prepared_background(entry: BackgroundEntry, width: int, height: int, plane: PlaneConfig,
                        ) -> tuple[Background, Support, BackgroundLook]:
    """A background at the output size, its support region and look (loaded once per worker)."""
    background = load_background(entry.source, width, height)
    support = support_region(background, entry.plane, plane)
    return background, support, background_look(background, support, plane.distance_m)

"""One scene of the render stage (its batch unit), resumed frame by frame.

A scene is one background and one set of objects (and distractors), with per-instance
materials; each of its frames places the set anew (random positions and yaws), draws new
lights and tints, renders, composites and writes (:mod:`kgdata.render.frame`). The scene and
each frame derive their generators from (seed, "render", key), so the same recipe gives
byte-identical files whatever the number of workers.

Resume works at two levels. A scene whose ``scene.json`` records the same input hash is
skipped. Within a scene, ``.frames.json`` records each frame's outcome (written with its
warnings, or skipped with the reason) as soon as all of the frame's files are written; a
killed scene restarts at its first frame without such a record (files of a frame a kill cut
short are rewritten) and gives the bytes an uninterrupted run gives: the scene's setup is
drawn again from its own generator, every frame from its own, and the contact sheet is built
from what the frames wrote (read back for the frames kept). ``.frames.json`` goes once
``scene.json`` is written.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

import kgdata
from kgdata.batch.units import UnitResult
from kgdata.categories import category as lookup_category
from kgdata.config import RenderConfig
from kgdata.errors import InputError
from kgdata.io.atomic import write_bytes, write_json
from kgdata.io.nocs import (
    FRAME_SUFFIXES,
    encode_coord,
    encode_frame,
    encode_png,
    frame_path,
    read_color,
    read_label,
    read_mask,
    write_frame,
    write_scene_camera,
)
from kgdata.mesh.appearance import Appearance, Material
from kgdata.render import STAGE
from kgdata.render.background import Background
from kgdata.render.frame import SceneObject, render_frame
from kgdata.render.materials import surface_finish
from kgdata.render.placement import PlacementError, Placer
from kgdata.render.pool import (
    BackgroundEntry,
    ModelEntry,
    cached_appearance,
    cached_model,
    cached_spec,
    prepared_background,
    worker_renderer,
)
from kgdata.render.sheet import annotate, contact_sheet, frame_panel
from kgdata.render.textures import procedural_appearance
from kgdata.seeding import unit_rng

SCENE_RECORD = "scene.json"
#: The frames of an unfinished scene that are complete (hidden: a working file).
FRAME_RECORD = ".frames.json"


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


def object_appearance(entry: ModelEntry, mesh: trimesh.Trimesh, config: RenderConfig,
                      rng: np.random.Generator) -> tuple[Appearance, float, float]:
    """The appearance an object is drawn with (``config.textures``), its roughness and
    metallic share.

    ``auto`` treats a model as unknown when its ``meta.json`` records so or when what its
    files hold is (:attr:`Appearance.kind`: models normalised before the record existed), and
    draws the category's procedural materials for it, as for a model without appearance.
    """
    if config.textures == "flat":
        roughness = float(rng.uniform(0.3, 1.0))
        flat = Material("flat", np.append(rng.uniform(0.1, 0.95, 3), 1.0), roughness=roughness)
        return Appearance([flat], np.zeros(len(mesh.faces), np.int32)), roughness, 0.0
    appearance = None
    if config.textures in ("auto", "source"):
        appearance, unknown = cached_appearance(str(entry.path))
        if config.textures == "auto" and unknown:
            appearance = None
    if appearance is None or appearance.kind == "none":
        appearance = procedural_appearance(mesh.vertices, mesh.faces, entry.category, rng)
    roughness, metallic = surface_finish(mesh, appearance)
    return appearance, roughness, metallic


def scene_object(entry: ModelEntry, config: RenderConfig, rng: np.random.Generator,
                 out_dir: Path) -> SceneObject:
    """Load a model and size it (its own metric size, or the category's, with jitter)."""
    mesh, bbox, diagonal = cached_model(str(entry.path))
    known = lookup_category(entry.category)
    scale = known.typical_diagonal if config.size == "category" and known else diagonal
    if config.size_jitter > 0:
        scale *= 1.0 + rng.uniform(-config.size_jitter, config.size_jitter)
    body_radius = None
    if entry.category == "mug":  # the body's radius: the largest |z| (the handle is at +x)
        body_radius = float(np.abs(np.asarray(mesh.vertices)[:, 2]).max())
    appearance, roughness, metallic = object_appearance(entry, mesh, config, rng)
    return SceneObject(entry, cached_spec(str(entry.path), float(scale)), bbox[0] - bbox[1],
                       body_radius, appearance, roughness, metallic,
                       os.path.relpath(entry.path, out_dir))


def choose(pool: tuple[ModelEntry, ...], count: int, rng: np.random.Generator,
           ) -> list[ModelEntry]:
    """``count`` entries of ``pool`` (without repetition while the pool allows)."""
    if count == 0:
        return []
    picks = rng.choice(len(pool), size=count, replace=len(pool) < count)
    return [pool[int(i)] for i in picks]


# --- records --------------------------------------------------------------------------------

def read_scene_record(scene_dir: Path) -> dict | None:
    """The ``scene.json`` of a finished scene, or ``None``."""
    try:
        return json.loads((scene_dir / SCENE_RECORD).read_text("utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def completed_frames(scene_dir: Path, input_hash: str) -> dict[int, dict]:
    """The frames a killed run of this scene completed: frame -> its outcome (``warnings``,
    or ``skipped`` with the reason), from ``.frames.json`` when it records ``input_hash``;
    a written frame counts only while every one of its files is there."""
    try:
        record = json.loads((scene_dir / FRAME_RECORD).read_text("utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}
    if not isinstance(record, dict) or record.get("input_hash") != input_hash \
            or not isinstance(record.get("frames"), dict):
        return {}
    done = {}
    for name, outcome in record["frames"].items():
        written = isinstance(outcome, dict) and {"warnings", "instances"} <= outcome.keys()
        if not (name.isdigit() and (written or isinstance(outcome, dict)
                                    and "skipped" in outcome)):
            continue  # not a record this module wrote: the frame is rendered again
        frame = int(name)
        if not written or all(frame_path(scene_dir, frame, s).is_file()
                              for s in FRAME_SUFFIXES):
            done[frame] = outcome
    return done


def write_frame_record(scene_dir: Path, input_hash: str, outcomes: dict[int, dict]) -> None:
    """``.frames.json``: the outcome of every complete frame of the scene so far."""
    write_json(scene_dir / FRAME_RECORD, {"input_hash": input_hash,
                                          "frames": {f"{f:04d}": o for f, o in outcomes.items()}})


def written_panel(scene_dir: Path, frame: int, background: Background) -> np.ndarray:
    """The contact-sheet panel of a frame from its files (a frame kept from a killed run)."""
    coord = cv2.imread(str(frame_path(scene_dir, frame, "coord")), cv2.IMREAD_COLOR)
    if coord is None:
        raise InputError(frame_path(scene_dir, frame, "coord"), "cannot be decoded as an image")
    return frame_panel(annotate(read_color(frame_path(scene_dir, frame, "color")),
                                read_label(frame_path(scene_dir, frame, "label")),
                                background.intrinsics),
                       read_mask(frame_path(scene_dir, frame, "mask")), coord)


# --- one scene ------------------------------------------------------------------------------

def render_scene(unit: SceneUnit) -> UnitResult:
    """Render and write one scene folder: skipped when up to date, resumed at its first
    incomplete frame when a killed run left some."""
    key = f"{unit.index:05d}"
    scene_dir = unit.out_dir / key
    record = read_scene_record(scene_dir)
    if record is not None and record.get("input_hash") == unit.input_hash:
        (scene_dir / FRAME_RECORD).unlink(missing_ok=True)
        return UnitResult(key, "skipped", warnings=record.get("warnings", []))
    (scene_dir / SCENE_RECORD).unlink(missing_ok=True)
    outcomes = completed_frames(scene_dir, unit.input_hash)
    resumed = [f for f in unit.frames if f in outcomes]
    config = unit.config
    timings = {"background": 0.0, "setup": 0.0, "place": 0.0, "passes": 0.0,
               "composite": 0.0, "encode": 0.0, "write": 0.0}
    clock = time.perf_counter()
    rng = unit_rng(config.seed, STAGE, f"scene/{unit.index}")
    chosen = unit.backgrounds[int(rng.integers(len(unit.backgrounds)))]
    background, support, look = prepared_background(chosen, config.width, config.height,
                                                     config.plane)
    timings["background"] = time.perf_counter() - clock

    clock = time.perf_counter()
    entries = choose(unit.objects, config.objects, rng)
    entries += [ModelEntry(e.path, e.category, 0, e.model_id)
                for e in choose(unit.distractors, config.distractors, rng)]
    objects = [scene_object(entry, config, rng, unit.out_dir) for entry in entries]
    renderer = worker_renderer(config.width, config.height)
    renderer.set_intrinsics(background.intrinsics)
    renderer.set_objects([o.spec.mesh for o in objects], [o.appearance for o in objects])
    placer = Placer([o.spec for o in objects], support, background.intrinsics,
                    config.placement_tries)
    write_scene_camera(scene_dir, {**background.intrinsics.to_json(),
                                   "background": {"key": chosen.source.key,
                                                  "color": str(chosen.source.color),
                                                  "depth": str(chosen.source.depth)},
                                   "plane": chosen.plane.to_json()})
    timings["setup"] = time.perf_counter() - clock

    panels: dict[int, np.ndarray] = {}
    for frame in unit.frames:
        if frame in outcomes:
            continue
        name = f"{key}/{frame:04d}"
        frame_rng = unit_rng(config.seed, STAGE, name)
        try:
            data, frame_timings, frame_warnings = render_frame(
                renderer, background, support, objects, placer, config, frame_rng, look)
        except PlacementError as exc:
            outcomes[frame] = {"skipped": str(exc)}
            write_frame_record(scene_dir, unit.input_hash, outcomes)
            continue
        for step, seconds in frame_timings.items():
            timings[step] += seconds
        clock = time.perf_counter()
        coord = encode_coord(data.coord, data.mask)
        encoded = encode_frame(data, coord)
        timings["encode"] += time.perf_counter() - clock
        clock = time.perf_counter()
        write_frame(scene_dir, frame, data, encoded)
        outcomes[frame] = {"warnings": frame_warnings, "instances": len(data.instances)}
        write_frame_record(scene_dir, unit.input_hash, outcomes)
        timings["write"] += time.perf_counter() - clock
        if config.contact_sheet:
            panels[frame] = frame_panel(annotate(data.color, data.instances,
                                                 background.intrinsics), data.mask,
                                        coord)

    written = [f for f in unit.frames if "skipped" not in outcomes[f]]
    skipped = {f"{key}/{f:04d}": outcomes[f]["skipped"] for f in unit.frames
               if "skipped" in outcomes[f]}
    if not written:
        first = next(iter(skipped.values()))
        return UnitResult(key, "failed", path=str(scene_dir),
                          reason=f"every frame skipped: {first}", info={"skipped": skipped})
    if config.contact_sheet:
        sheet = [panels[f] if f in panels else written_panel(scene_dir, f, background)
                 for f in written]
        titles = [f"{f:04d}: {outcomes[f]['instances']} objects" for f in written]
        image = cv2.cvtColor(contact_sheet(sheet, titles, columns=2, thumb_width=720),
                             cv2.COLOR_RGB2BGR)
        write_bytes(scene_dir / "contact_sheet.png", encode_png(image, photo=True))
    warnings = [f"{key}/{f:04d}: {w}" for f in written for w in outcomes[f]["warnings"]]
    warnings += [f"{name} skipped: {reason}" for name, reason in skipped.items()]
    write_json(scene_dir / SCENE_RECORD, {
        "input_hash": unit.input_hash, "background": chosen.source.key,
        "frames": [f"{f:04d}" for f in written], "skipped": skipped, "warnings": warnings,
        "timings": {k: round(v, 4) for k, v in timings.items()},
        "kgdata_version": kgdata.__version__})
    (scene_dir / FRAME_RECORD).unlink(missing_ok=True)
    return UnitResult(key, "done", warnings=warnings,
                      info={"timings": timings, "frames": len(written), "skipped": skipped,
                            "resumed": [f"{f:04d}" for f in resumed]})

"""One instance of the normalize stage: a raw category mesh to a canonical NOCS model.

Per instance: load (resolving alternatives, merging parts), validate, repair, decide units,
orient (given axes, source axes, or template matching), normalise to the NOCS frame (tight
bbox centred at 0, diagonal 1), sample surface points, and write through
:mod:`kgdata.io.models`. The raw-to-NOCS transform is ``T = S(1/d) · Tr(-c) · R · S(u)`` with
``u`` the unit scale to metres, ``R`` the orientation, ``c`` the bbox centre of the oriented
metric mesh and ``d`` its bbox diagonal (the metric NOCS scale).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

import kgdata
from kgdata.batch.units import UnitResult
from kgdata.categories import category as lookup_category
from kgdata.categories import is_symmetric
from kgdata.color import ALBEDO_BOUNDS
from kgdata.config import NormalizeConfig
from kgdata.errors import InputError
from kgdata.geometry import bbox_center_extents, rotation_from_up_front, transform_points
from kgdata.io import hashing
from kgdata.io.hashing import sha256_file
from kgdata.io.lock import tree_relation
from kgdata.io.models import MODEL_FORMAT, read_meta, write_model
from kgdata.mesh.appearance import (
    CONSTANT_COLOR_LEVELS,
    DEFAULT_GREYS,
    TEXTURE_SUFFIXES,
    Appearance,
    clamp_albedo,
    load_appearance,
    merge_sources,
    no_appearance,
    obj_texture_files,
    transfer,
)
from kgdata.mesh.load import (
    InstanceSource,
    candidate_files,
    check_obj_complete,
    load_instance,
)
from kgdata.mesh.orient import Orientation, orient_to_templates
from kgdata.mesh.repair import repair_mesh, validate_mesh
from kgdata.mesh.sample import sample_points_with_normals, sample_surface
from kgdata.mesh.units import decide_units
from kgdata.seeding import unit_rng
from kgdata.shapes.templates import canonical_templates
from kgdata.stages import NORMALIZE

STAGE = NORMALIZE.name
#: Surface samples used for the orientation search.
ORIENTATION_POINTS = 512


@dataclass(frozen=True)
class NormalizeUnit:
    """One instance to normalise: where it comes from, where it goes, how."""

    source: InstanceSource
    out_dir: Path
    config: NormalizeConfig


def input_hash(source: InstanceSource, config: NormalizeConfig) -> str:
    """Hash of everything the instance's outputs depend on: source bytes, options, format."""
    files, _ = candidate_files(source, config.mesh_glob)
    base = source.root if source.root.is_dir() else source.root.parent
    return hashing.input_hash({
        "format": MODEL_FORMAT,
        "kgdata_version": kgdata.__version__,  # templates and methods change with releases
        "category": source.category,
        "options": config.fingerprint(),
        "files": [[str(p.relative_to(base)), sha256_file(p)] for p in files],
        # Material and texture files change the appearance written with the model.
        "appearance_files": [[str(p.relative_to(base)), sha256_file(p)]
                             for p in appearance_inputs(source, files)],
        # what counts as unknown appearance and the albedo bounds change the recorded appearance
        "appearance_rules": [ALBEDO_BOUNDS, DEFAULT_GREYS, CONSTANT_COLOR_LEVELS],
        # the templates an automatic orientation matches (they change with their generators)
        "templates": [hashing.array_digest(t)
                      for t in canonical_templates(source.category, ORIENTATION_POINTS)]
        if config.orient == "auto" and config.up is None else [],
    })


def appearance_inputs(source: InstanceSource, files: list[Path]) -> list[Path]:
    """Material libraries and texture images an instance's appearance may come from."""
    suffixes = TEXTURE_SUFFIXES | {".mtl"}
    if source.root.is_dir():
        return sorted(p for p in source.root.rglob("*")
                      if p.is_file() and p.suffix.lower() in suffixes)
    found = set()
    for path in files:
        found |= {p for p in obj_texture_files(path).values() if p.is_file()}
    return sorted(found)


def carry_appearance(files: list[Path], vertices: np.ndarray, faces: np.ndarray,
                     ) -> tuple[Appearance, list[str]]:
    """The appearance of the source files carried onto the repaired mesh, and warnings.

    Unknown appearance (:attr:`Appearance.kind`) is kept as the files give it, with a warning
    naming them; known appearance has its albedo clamped (:func:`clamp_albedo`, counted in
    ``meta.json``'s ``appearance.albedo_clamp``)."""
    sources = [load_appearance(path) for path in files]
    if any(source is None for source in sources):
        return no_appearance(len(faces)), ["appearance could not be read; none is kept"]
    appearance = transfer(merge_sources(sources), vertices, faces)
    warnings = list(appearance.warnings)
    if appearance.kind == "unknown":
        names = ", ".join(path.name for path in files)
        warnings.append(f"{names}: the appearance carries no information ("
                        f"{'; '.join(appearance.unknown_reasons())}): recorded as unknown, "
                        "rendered with the category's procedural materials (textures = auto)")
        return appearance, warnings
    if appearance.kind == "none":
        return appearance, warnings
    clamped = clamp_albedo(appearance)
    if any(clamped.clamped.values()):
        counts = ", ".join(f"{n} {what.replace('_', ' ')}" for what, n in clamped.clamped.items()
                           if n)
        warnings.append(f"{files[0].name}: albedo outside the range of real materials moved "
                        f"into it ({counts})")
    return clamped, warnings


#: A NOCS category's object spans at least this share of its longest side in every axis
#: (a single triangle or a flat sheet has no volume to normalise).
MIN_THICKNESS = 1e-3


def check_volume(mesh: trimesh.Trimesh, category: str, path: Path) -> None:
    """Refuse a mesh without volume (one triangle, a flat sheet) for a NOCS category.

    Raises
    ------
    InputError
        Naming the file, the face count and the extents.
    """
    if lookup_category(category) is None:
        return  # distractors may be anything
    extents = np.sort(np.ptp(np.asarray(mesh.vertices), axis=0))
    if len(mesh.faces) < 4 or extents[0] <= MIN_THICKNESS * extents[2]:
        raise InputError(path, f"no volume ({len(mesh.faces)} faces, extents "
                         f"{np.round(extents, 6).tolist()}): a {category} needs a solid mesh")


def check_sources(src: Path, out_dir: Path, sources: list[InstanceSource]) -> None:
    """Refuse a run that would read its own output (``--out`` inside SRC) or give two
    instances one model id (``a b`` and ``a_b``: meta.txt fields are space-separated)."""
    if tree_relation(out_dir, src) in ("is", "lies inside"):
        raise InputError(out_dir, f"inside the source folder {src}: the models written there "
                         "would be read as raw meshes; write them elsewhere")
    seen: dict[tuple[str, str], str] = {}
    for source in sources:
        model_id = "_".join(source.instance.split())
        other = seen.setdefault((source.category, model_id), source.instance)
        if other != source.instance:
            raise InputError(src, f"instances {other!r} and {source.instance!r} of "
                             f"{source.category} map to one model id {model_id!r}: rename one")


def choose_rotation(points: np.ndarray, category: str, config: NormalizeConfig,
                    ) -> tuple[np.ndarray, dict, list[str]]:
    """Rotation from source axes to the canonical frame, its record, and warnings.

    Parameters
    ----------
    points
        (N, 3) surface samples of the metric mesh.
    """
    if config.up is not None:
        rotation = rotation_from_up_front(config.up, config.front)
        return rotation, {"method": "given", "up": config.up, "front": config.front}, []
    if config.orient == "none":
        return np.eye(3), {"method": "none"}, []
    templates = canonical_templates(category, ORIENTATION_POINTS)
    if not templates:
        warning = (f"no canonical template for category {category!r}: "
                   "source orientation kept (--orient auto needs one of the six NOCS categories)")
        return np.eye(3), {"method": "none", "reason": "no template"}, [warning]
    found: Orientation = orient_to_templates(points, templates, is_symmetric(category))
    record = {"method": "auto", "score": round(found.score, 6), "margin": round(found.margin, 4)}
    warnings = []
    if found.margin < 1.05 and not is_symmetric(category):
        warnings.append(f"orientation uncertain (margin {found.margin:.3f} to the next up axis)")
    return found.rotation, record, warnings


def normalize_instance(source: InstanceSource, config: NormalizeConfig,
                       ) -> tuple[trimesh.Trimesh, np.ndarray, dict, dict[str, float],
                                  Appearance]:
    """Normalise one instance in memory.

    Returns
    -------
    mesh
        The repaired mesh in the NOCS frame.
    points
        (config.points, 6) float32 NOCS surface points with normals.
    meta
        The ``meta.json`` content (without ``input_hash``).
    timings
        Seconds spent in load, repair, appearance, orient and sample.
    appearance
        The source's appearance aligned with ``mesh.faces`` (UVs and colours untouched by the
        NOCS transform).
    """
    rng = unit_rng(config.seed, STAGE, source.key)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    loaded = load_instance(source, config.mesh_glob)
    for path in loaded.files:
        check_obj_complete(path)
    first_file = loaded.files[0]
    validate_mesh(loaded.mesh, first_file)
    timings["load"] = time.perf_counter() - clock
    clock = time.perf_counter()

    mesh, repairs = repair_mesh(loaded.mesh)
    validate_mesh(mesh, first_file)
    check_volume(mesh, source.category, first_file)
    timings["repair"] = time.perf_counter() - clock
    clock = time.perf_counter()

    appearance, appearance_warnings = carry_appearance(
        loaded.files, np.asarray(mesh.vertices), np.asarray(mesh.faces))
    timings["appearance"] = time.perf_counter() - clock
    clock = time.perf_counter()

    raw_center, raw_extents = bbox_center_extents(np.asarray(mesh.vertices))
    units = decide_units(float(np.linalg.norm(raw_extents)), source.category, config.units)
    metric = trimesh.Trimesh((mesh.vertices - raw_center) * units.scale, mesh.faces, process=False)
    samples, _ = sample_surface(metric, ORIENTATION_POINTS, rng)
    rotation, orientation, orient_warnings = choose_rotation(samples, source.category, config)
    timings["orient"] = time.perf_counter() - clock
    clock = time.perf_counter()

    # raw -> metric (centred) -> oriented; then centre the oriented bbox and scale to diagonal 1.
    to_oriented = np.eye(4)
    to_oriented[:3, :3] = rotation * units.scale
    to_oriented[:3, 3] = -rotation @ raw_center * units.scale
    oriented = transform_points(to_oriented, np.asarray(mesh.vertices))
    center, extents = bbox_center_extents(oriented)
    diagonal = float(np.linalg.norm(extents))
    to_nocs = np.eye(4)
    to_nocs[:3, :3] /= diagonal
    to_nocs[:3, 3] = -center / diagonal
    raw_to_nocs = to_nocs @ to_oriented
    nocs_mesh = trimesh.Trimesh(transform_points(to_nocs, oriented), mesh.faces, process=False)
    points = sample_points_with_normals(nocs_mesh, config.points, rng)
    timings["sample"] = time.perf_counter() - clock

    known = lookup_category(source.category)
    warnings = (loaded.warnings + appearance_warnings + orient_warnings
                + ([units.warning] if units.warning else []))
    base = source.root if source.root.is_dir() else source.root.parent
    meta = {
        "format": MODEL_FORMAT,
        "category": source.category,
        "class_id": known.id if known else 0,
        "instance": source.instance,
        "source": {
            "root": str(source.root),
            "files": [{"path": str(p.relative_to(base)), "sha256": sha256_file(p)}
                      for p in loaded.files],
            "ignored": loaded.ignored,
        },
        "units": {"units": units.units, "scale_to_m": units.scale, "source": units.source},
        "metric_extents": extents.tolist(),
        "metric_diagonal": diagonal,
        "raw_to_nocs": raw_to_nocs.tolist(),
        "orientation": {**orientation, "rotation": rotation.tolist()},
        "repairs": repairs,
        "watertight": bool(mesh.is_watertight),
        "appearance": appearance.summary(),
        "vertices": len(nocs_mesh.vertices),
        "faces": len(nocs_mesh.faces),
        "points": int(len(points)),
        "warnings": warnings,
        "kgdata_version": kgdata.__version__,
    }
    return nocs_mesh, points, meta, timings, appearance


def normalize_unit(unit: NormalizeUnit) -> UnitResult:
    """Normalise and write one instance, or skip it when its outputs are up to date."""
    key = unit.source.key
    folder = unit.out_dir / unit.source.category / unit.source.instance
    digest = input_hash(unit.source, unit.config)
    existing = read_meta(folder)
    if existing is not None and existing.get("input_hash") == digest:
        return UnitResult(key, "skipped", warnings=existing.get("warnings", []))
    mesh, points, meta, timings, appearance = normalize_instance(unit.source, unit.config)
    meta["input_hash"] = digest
    write_model(folder, mesh, points, meta, appearance)
    return UnitResult(key, "done", warnings=meta["warnings"],
                      info={"timings": timings, "faces": meta["faces"],
                            "units": meta["units"]["units"],
                            "metric_diagonal": meta["metric_diagonal"]})

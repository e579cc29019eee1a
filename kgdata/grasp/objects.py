"""The work units of the ``grasp objects`` stage: blocks of an object's grasp points labelled
(:mod:`kgdata.grasp.labels`), then streamed into one label file per instance
(:mod:`kgdata.io.grasps`). Blocks bound memory, run in parallel and resume; the entry point is
:func:`kgdata.grasp.stage.run_grasp_objects`.
"""

from __future__ import annotations

import functools
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

import kgdata
from kgdata.batch.units import UnitResult
from kgdata.config import GraspObjectsConfig
from kgdata.grasp.candidates import fibonacci_views, inplane_angles
from kgdata.grasp.force_closure import FRICTION_LEVELS
from kgdata.grasp.gripper import GripperConfig, gripper_geometry
from kgdata.grasp.labels import ObjectGeometry, label_points, prepare_object
from kgdata.io import hashing
from kgdata.io.atomic import write_json
from kgdata.io.grasps import (
    LABEL_FORMAT,
    LabelGrid,
    write_grasp_labels,
    write_label_part,
)
from kgdata.io.models import read_meta, read_model
from kgdata.seeding import unit_rng
from kgdata.stages import GRASP_OBJECTS

STAGE = GRASP_OBJECTS.name


@dataclass(frozen=True)
class ObjectJob:
    """One instance: its model folder, where its labels go, the options."""

    model_dir: Path
    out_dir: Path
    config: GraspObjectsConfig
    gripper: GripperConfig

    @property
    def key(self) -> str:
        return f"{self.model_dir.parent.name}/{self.model_dir.name}"

    @property
    def label_path(self) -> Path:
        return label_path(self.out_dir, self.key)

    @property
    def parts_dir(self) -> Path:
        return self.label_path.parent / f".{self.model_dir.name}.parts"


@dataclass(frozen=True)
class BlockUnit:
    """Grasp points ``start:stop`` of one instance."""

    job: ObjectJob
    start: int
    stop: int
    digest: str

    @property
    def part_path(self) -> Path:
        return self.job.parts_dir / f"{self.start:07d}-{self.digest[:12]}.npz"


def label_path(out_dir: Path, key: str) -> Path:
    """``<out>/<category>/<instance>.npz`` of an instance key ``category/instance``."""
    category, instance = key.split("/", 1)
    return Path(out_dir) / category / f"{instance}.npz"


def input_hash(model_dir: Path, config: GraspObjectsConfig, gripper: GripperConfig) -> str:
    """Hash of the model files, options, gripper and format (the resume check)."""
    return hashing.input_hash({"format": LABEL_FORMAT, "kgdata_version": kgdata.__version__,
                               "options": config.fingerprint(),
                               "gripper": gripper.model_dump(mode="json")},
                              [model_dir / "model.obj", model_dir / "meta.json"])


@functools.lru_cache(maxsize=2)
def _prepared(model_dir: str, config_json: str, empty_voxel: float) -> ObjectGeometry:
    config = GraspObjectsConfig.model_validate_json(config_json)
    record = read_model(Path(model_dir))
    scale = record.metric_diagonal
    nocs = record.mesh()
    mesh = trimesh.Trimesh(np.asarray(nocs.vertices) * scale, nocs.faces, process=False)
    key = f"{Path(model_dir).parent.name}/{Path(model_dir).name}"
    return prepare_object(mesh, config, unit_rng(config.seed, STAGE, key), key, scale,
                          empty_voxel)


def prepared(job: ObjectJob) -> ObjectGeometry:
    """The instance's :class:`~kgdata.grasp.labels.ObjectGeometry` (cached per process)."""
    return _prepared(str(job.model_dir), job.config.model_dump_json(),
                     job.gripper.empty_voxel)


def label_block(unit: BlockUnit) -> UnitResult:
    """Label one block of grasp points into its part file (skipped when already there)."""
    key = f"{unit.job.key}#{unit.start}"
    if unit.part_path.is_file():
        return UnitResult(key, "skipped")
    obj = prepared(unit.job)
    geometry = gripper_geometry(unit.job.gripper)
    clock = time.perf_counter()
    labels = label_points(obj, obj.grasp_points[unit.start:unit.stop], unit.job.config, geometry)
    seconds = time.perf_counter() - clock
    write_label_part(unit.part_path, **labels)
    return UnitResult(key, "done", warnings=obj.warnings,
                      info={"candidates": int(labels["scores"].size), "label_seconds": seconds})


def best_candidates(scores: np.ndarray, collision: np.ndarray, offsets: np.ndarray,
                    first_point: int) -> np.ndarray:
    """The best collision-free candidate of each point of a block: (K, 6) rows ``[point, view,
    angle, depth index, width, mu]`` (points without one are left out)."""
    ok = ~collision & (scores > 0)
    flat = np.where(ok, scores, np.inf).reshape(len(scores), -1)
    best = np.argmin(flat, axis=1)
    has = np.isfinite(flat[np.arange(len(flat)), best])
    rows = []
    for i in np.flatnonzero(has):
        v, a, d = np.unravel_index(best[i], scores.shape[1:])
        rows.append([first_point + i, v, a, d, offsets[i, v, a, d, 2], scores[i, v, a, d]])
    return np.asarray(rows, np.float64).reshape(-1, 6)


def finish_object(job: ObjectJob, blocks: list[BlockUnit], digest: str,
                  figure_grasps: int = 16) -> dict:
    """Stream an instance's parts into its label file; write its record and picture."""
    from kgdata.grasp.figures import best_grasps_figure

    obj = prepared(job)
    config = job.config
    parts = [b.part_path for b in blocks]
    per_mu = {f"{level:.1f}": 0 for level in FRICTION_LEVELS}
    free, best = 0, []
    for block, part in zip(blocks, parts, strict=True):
        with np.load(part) as data:
            scores, collision, offsets = data["scores"], data["collision"], data["offsets"]
        ok = ~collision & (scores > 0)
        free += int(ok.sum())
        levels, counts = np.unique(np.round(scores[ok], 1), return_counts=True)
        for level, count in zip(levels, counts, strict=True):
            per_mu[f"{level:.1f}"] += int(count)
        best.append(best_candidates(scores, collision, offsets, block.start))
    write_grasp_labels(job.label_path, obj.grasp_points, parts, LabelGrid(
        fibonacci_views(config.views), inplane_angles(config.angles), np.asarray(config.depths),
        FRICTION_LEVELS, job.gripper.model_dump(mode="json")))
    grid = {"views": config.views, "angles": config.angles, "depths": list(config.depths),
            "friction_levels": FRICTION_LEVELS.tolist()}
    candidates = len(obj.grasp_points) * config.views * config.angles * len(config.depths)
    record = {
        # the model relative to this record: the same bytes wherever the output tree lies
        "format": LABEL_FORMAT, "model": os.path.relpath(job.model_dir, job.label_path.parent),
        "category": job.model_dir.parent.name, "instance": job.model_dir.name,
        "model_input_hash": (read_meta(job.model_dir) or {}).get("input_hash"),
        "metric_diagonal": obj.metric_diagonal,
        "gripper": job.gripper.model_dump(mode="json"), "grid": grid,
        "counts": {"points": len(obj.grasp_points), "candidates": candidates,
                   "collision_free": free, "per_mu": per_mu},
        "warnings": obj.warnings, "input_hash": digest, "kgdata_version": kgdata.__version__,
    }
    best = np.vstack(best)
    if len(best):  # the lowest mu first; spread over the object by taking every k-th
        best = best[np.lexsort((best[:, 0], best[:, 5]))]
        best = best[:: max(1, len(best) // figure_grasps)][:figure_grasps]
    best_grasps_figure(job.label_path.with_suffix(".png"), obj.surface_points, obj.grasp_points,
                       best, grid, gripper_geometry(job.gripper),
                       f"{job.key}: {len(best)} of the best collision-free grasps "
                       f"({free} of {candidates} candidates)")
    write_json(job.label_path.with_suffix(".json"), record)
    shutil.rmtree(job.parts_dir, ignore_errors=True)
    return record

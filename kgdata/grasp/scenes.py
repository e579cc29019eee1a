"""The ``grasp scenes`` work unit: scene collision labels and point-wise graspness of a frame.

For each frame of a NOCS-format scene folder (:mod:`kgdata.io.nocs`): every labelled instance's
candidates with a force-closure label and no self-collision (its
:class:`~kgdata.grasp.model_cache.CandidateTable`, made once per model) are put in the camera
frame with the instance's pose and checked against the other instances' meshes and the support
plane (:class:`~kgdata.grasp.collision.SceneCollider`: ``collision = "fast"`` decides from the
obstacles' distance fields and exact triangle tests, ``"exact"`` runs FCL on every pair; the
flags are the same). Graspness follows per label point (eq. 6) and is carried to the
instance's observed (depth back-projected) points by nearest neighbour. With
``collision_scope = "observed"`` only the label points some observed point takes its value from
are tested: the observed graspness is unchanged, the other candidates stay flagged in the
collision grids and their ``label_graspness`` is NaN. The entry point is
:func:`kgdata.grasp.stage.run_grasp_scenes`; outputs: :mod:`kgdata.io.grasps`.

Memory: a frame holds the candidate tables, distance fields and triangle grids of its models
(a worker keeps ``cache_models`` of them) and tests ``chunk_candidates`` at a time; the
collision grids are written from their free candidates (:class:`~kgdata.io.npz.SparseBool`),
never made whole. :data:`WORKER_MEMORY_BOUND_MIB` is the documented peak.

Object labels are metric at the model's ``metric_diagonal``; an instance rendered at another
scale s gets its label points scaled by s / metric_diagonal (with a warning beyond 2 %: the
widths and collision flags were computed for the labelled size).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

import kgdata
from kgdata.batch.runner import UnitResult
from kgdata.config import GraspScenesConfig
from kgdata.errors import InputError
from kgdata.geometry import backproject_pixels
from kgdata.grasp.collision import SceneCollider, obstacle_arrays
from kgdata.grasp.graspness import carry_to_observed, table_graspness
from kgdata.grasp.gripper import GripperConfig, gripper_from_dict, gripper_geometry
from kgdata.grasp.model_cache import CandidateTable, ModelCache
from kgdata.grasp.objects import label_path
from kgdata.io import nocs
from kgdata.io.grasps import (
    label_identity_problem,
    read_graspness,
    read_label_record,
    write_graspness,
)
from kgdata.io.hashing import input_hash
from kgdata.io.models import read_model
from kgdata.io.npz import Streamed, write_npz
from kgdata.stages import GRASP_SCENES

STAGE = GRASP_SCENES.name
SCALE_TOLERANCE = 0.02
#: Documented peak memory (MiB) of one worker labelling frames of five objects with full-grid
#: labels of 3,000 points each (tests/test_grasp_scenes_memory.py measures it) ...
WORKER_MEMORY_BOUND_MIB = 1024
#: ... and of the first worker on a machine, which also compiles the collision kernels (numba
#: caches them for the others).
COLD_WORKER_MEMORY_BOUND_MIB = 1536


@dataclass
class SceneInstance:
    """An instance of a frame, ready for the stage.

    Attributes
    ----------
    inst_id
        Its id in the mask.
    pose
        (4, 4) metric object frame -> camera (R, t of the frame's sRT).
    mesh
        The metric mesh (NOCS mesh times the frame's scale), object frame.
    labels
        Its label file, or ``None`` (an obstacle only).
    record
        The label's ``<instance>.json``.
    """

    inst_id: int
    pose: np.ndarray
    mesh: trimesh.Trimesh
    labels: Path | None
    record: dict | None
    label_scale: float = 1.0
    key: str = ""
    warnings: list[str] = field(default_factory=list)
    scale: float = 1.0
    nocs_mesh: trimesh.Trimesh | None = None
    model_hash: str | None = None


def _model_key(instance: nocs.NocsInstance) -> str:
    path = Path(instance.model_path)
    return f"{path.parent.name}/{path.name}"


@functools.lru_cache(maxsize=64)
def _model_mesh(folder: str, stamp: tuple[int, ...]) -> tuple[str | None, trimesh.Trimesh]:
    """A model's input hash and NOCS mesh, read once per process while its files (``stamp``:
    their inodes, sizes and modification times; kgdata replaces files by renaming, so a rewrite
    changes the inode) stay the same."""
    model = read_model(Path(folder))
    return model.meta.get("input_hash"), model.mesh()


def model_mesh(folder: Path) -> tuple[str | None, trimesh.Trimesh]:
    """``(input hash, NOCS mesh)`` of a normalised model folder (cached per process)."""
    try:
        stats = [(folder / name).stat() for name in ("meta.json", "model.obj")]
        stamp = tuple(v for s in stats for v in (s.st_ino, s.st_size, s.st_mtime_ns))
    except OSError:
        stamp = ()  # read_model names what is missing
    return _model_mesh(str(folder), stamp)


def load_instances(label_file: Path, labels_dir: Path) -> list[SceneInstance]:
    """The instances of a frame's ``_label.json`` with meshes, poses and label files."""
    instances = []
    for entry in nocs.read_label(label_file):
        if not entry.model_path:
            raise InputError(label_file, f"instance {entry.inst_id} has no model_path")
        # labels name models relative to the dataset root: <root>/<scene>/<frame>_label.json
        folder = nocs.model_folder(label_file.parent.parent, entry)
        model_hash, nocs_mesh = model_mesh(folder)
        scale = entry.scale
        mesh = trimesh.Trimesh(np.asarray(nocs_mesh.vertices) * scale, nocs_mesh.faces,
                               process=False)
        pose = np.eye(4)
        pose[:3, :3] = entry.sRT[:3, :3] / scale
        pose[:3, 3] = entry.sRT[:3, 3]
        key = _model_key(entry)
        path = label_path(labels_dir, key)
        record = read_label_record(path) if path.is_file() else None
        if record is not None:
            problem = label_identity_problem(path, record, key, folder, model_hash)
            if problem:
                raise InputError(label_file, problem)
        item = SceneInstance(entry.inst_id, pose, mesh, path if record else None, record, key=key,
                             scale=scale, nocs_mesh=nocs_mesh,
                             model_hash=model_hash)
        if record is not None:
            item.label_scale = scale / float(record["metric_diagonal"])
            if abs(item.label_scale - 1.0) > SCALE_TOLERANCE:
                item.warnings.append(f"{key}: rendered at {scale:.4f} m, labelled at "
                                     f"{record['metric_diagonal']:.4f} m: labels scaled")
        instances.append(item)
    return instances


def camera_label_points(item: SceneInstance, table: CandidateTable) -> np.ndarray:
    """(Np, 3) float64 label points of ``item`` in the camera frame (scaled by
    ``label_scale``, then the instance's pose)."""
    return (table.points.astype(np.float64) * item.label_scale) @ item.pose[:3, :3].T \
        + item.pose[:3, 3]


def instance_collisions(item: SceneInstance, table: CandidateTable, camera_points: np.ndarray,
                        collider: SceneCollider, chunk: int) -> np.ndarray:
    """(C,) bool: the table's candidates of ``item`` that hit another object or the table.

    Candidates are put in the camera frame with the instance's pose (``camera_points``, from
    :func:`camera_label_points`) and tested ``chunk`` at a time (bounded memory).
    """
    # the grid's rotations in the camera frame, once: the candidates index them
    rotations = item.pose[:3, :3] @ table.rotations
    hit = np.zeros(len(table.point), bool)
    for start in range(0, len(hit), chunk):
        part = slice(start, start + chunk)
        hit[part] = collider.collide(rotations, camera_points, table.width[part],
                                     table.depths[table.depth[part]],
                                     rotation_index=table.rotation[part],
                                     origin_index=table.point[part])
    return hit


_CACHES: dict[tuple[str, int], ModelCache] = {}


def worker_cache(out_dir: Path, max_models: int) -> ModelCache:
    """This process's model cache for an output folder (files under ``<out>/cache``)."""
    key = (str(out_dir), max_models)
    if key not in _CACHES:
        _CACHES[key] = ModelCache(Path(out_dir) / "cache", max_models)
    return _CACHES[key]


def frame_hash(label_file: Path, instances: list[SceneInstance], config: GraspScenesConfig,
               gripper: GripperConfig | None) -> str:
    """Hash of the frame's labels, the label records used, the options and the format."""
    payload = {"kgdata_version": kgdata.__version__, "options": config.model_dump(mode="json"),
               "gripper": None if gripper is None else gripper.model_dump(mode="json"),
               "labels": [i.record.get("input_hash") if i.record else None
                                              for i in instances]}
    return input_hash(payload, [label_file])


@dataclass(frozen=True)
class FrameUnit:
    """One frame to label."""

    scene_dir: Path
    frame: int
    labels_dir: Path
    out_dir: Path
    config: GraspScenesConfig
    gripper: GripperConfig | None  # an override of the labels' gripper


def frame_outputs(unit: FrameUnit) -> tuple[Path, Path]:
    """``(<frame>_collision.npz, <frame>_graspness.npz)`` of a unit."""
    folder = unit.out_dir / unit.scene_dir.name
    return (folder / f"{unit.frame:04d}_collision.npz",
            folder / f"{unit.frame:04d}_graspness.npz")


def label_frame(unit: FrameUnit) -> UnitResult:
    """Collision labels and graspness of one frame (skipped when up to date)."""
    key = f"{unit.scene_dir.name}/{unit.frame:04d}"
    label_file = nocs.frame_path(unit.scene_dir, unit.frame, "label")
    if not label_file.is_file():
        raise InputError(label_file, "the frame has no _label.json (not a complete rendered "
                         "frame): nothing to label")
    clock = time.perf_counter()
    instances = load_instances(label_file, unit.labels_dir)
    collision_path, graspness_path = frame_outputs(unit)
    digest = frame_hash(label_file, instances, unit.config, unit.gripper)
    if graspness_path.is_file() and collision_path.is_file():
        try:
            if str(read_graspness(graspness_path).get("input_hash")) == digest:
                return UnitResult(key, "skipped")
        except InputError:
            pass
    warnings = [w for item in instances for w in item.warnings]
    labelled = [item for item in instances if item.labels is not None]
    warnings += [f"{item.key}: no grasp labels (instance {item.inst_id} is an obstacle only)"
                 for item in instances if item.labels is None]
    camera = nocs.read_scene_camera(unit.scene_dir)
    plane = camera.get("plane")
    plane = None if plane is None else (np.asarray(plane["normal"], float), float(plane["offset"]))
    graspness: dict[int, np.ndarray] = {}
    label_points: dict[int, np.ndarray] = {}
    stats = {"candidates": 0, "checks": 0, "certified": 0}
    fast = unit.config.collision == "fast"
    cache = worker_cache(unit.out_dir, unit.config.cache_models)
    data = {item.key: cache.get(item.key, lambda item=item: item.nocs_mesh, item.labels,
                                item.record.get("input_hash") if item.record else None,
                                item.model_hash) for item in instances}
    # every object's field and grid concatenated once; each collider takes its obstacles'
    obstacles = obstacle_arrays([data[item.key][1].scaled(item.scale) for item in instances],
                                [data[item.key][2].scaled(item.scale) for item in instances]) \
        if fast else None
    arrays = [Streamed("inst_ids", np.int32, (len(labelled),),
                       iter([np.asarray([i.inst_id for i in labelled], np.int32)]))]
    depth, mask = frame_depth_mask(unit.scene_dir, unit.frame, camera)
    observed = {item.inst_id: observed_points(depth, mask, camera, item.inst_id)
                for item in labelled}
    bvhs: dict = {}  # each obstacle's FCL model built once per frame
    for k, item in enumerate(labelled):
        table = data[item.key][0]
        camera_points = camera_label_points(item, table)
        label_points[item.inst_id] = camera_points.astype(np.float32)
        tested = None
        if unit.config.collision_scope == "observed":
            tested = np.zeros(len(camera_points), bool)
            tested[nearest_label_points(label_points[item.inst_id],
                                        observed[item.inst_id][2])] = True
            table = table.subset(tested[table.point])
        gripper = unit.gripper or gripper_from_dict(item.record["gripper"])
        geometry = gripper_geometry(gripper)
        others = [j for j, o in enumerate(instances) if o is not item]
        collider = SceneCollider(geometry, [(instances[j].mesh, instances[j].pose)
                                            for j in others], plane,
                                 fields=obstacles.subset(others) if fast else None,
                                 bvhs=bvhs)
        hit = instance_collisions(item, table, camera_points, collider,
                                  unit.config.chunk_candidates)
        stats["candidates"] += len(hit)
        stats["checks"] += collider.checks
        stats["certified"] += collider.certified
        values = table_graspness(table, hit, unit.config.mu_max)
        if tested is not None:  # points no observed point takes its value from: not tested
            values[~tested] = np.nan
        graspness[item.inst_id] = values
        arrays.append(table.collision_grid(f"arr_{k}", hit))
    write_npz(collision_path, arrays)
    seconds_collision = time.perf_counter() - clock

    out = observed_graspness(mask.shape, observed, graspness, label_points,
                             unit.config.graspable_threshold)
    out["mu_max"] = np.float32(unit.config.mu_max)
    out["input_hash"] = np.asarray(digest)
    if unit.config.figure:  # before the .npz, whose input hash marks the frame done
        from kgdata.grasp.figures import graspness_figure  # matplotlib: only when drawing

        color = nocs.read_color(nocs.frame_path(unit.scene_dir, unit.frame, "color"))
        graspness_figure(graspness_path.with_suffix(".png"), color, out["graspness_map"],
                         f"{key}: graspness (mu <= {unit.config.mu_max:g}, collision-free)")
    write_graspness(graspness_path, out)
    return UnitResult(key, "done", warnings=warnings,
                      info={"candidates": stats["candidates"], "checks": stats["checks"],
                            "certified": stats["certified"],
                            "timings": {"collision": seconds_collision,
                                        "total": time.perf_counter() - clock}})


def frame_depth_mask(scene_dir: Path, frame: int, camera: dict) -> tuple[np.ndarray, np.ndarray]:
    """The frame's depth (H, W) in metres (the composed depth where there is one) and mask."""
    depth_file = nocs.frame_path(scene_dir, frame, "composed")
    if not depth_file.is_file():
        depth_file = nocs.frame_path(scene_dir, frame, "depth")
    depth = nocs.read_depth(depth_file).astype(np.float64) * camera.get("depth_unit_m", 0.001)
    return depth, nocs.read_mask(nocs.frame_path(scene_dir, frame, "mask"))


def observed_points(depth: np.ndarray, mask: np.ndarray, camera: dict,
                    inst_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M,) rows, (M,) columns and (M, 3) camera-frame points of an instance's pixels with
    depth."""
    rows, cols = np.nonzero((mask == inst_id) & (depth > 0))
    return rows, cols, backproject_pixels(rows, cols, depth[rows, cols], camera["fx"],
                                          camera["fy"], camera["cx"], camera["cy"])


def nearest_label_points(label_points: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Sorted unique indices of the label points some observed point is nearest to (the only
    ones whose graspness reaches the observed points)."""
    if not len(observed) or not len(label_points):
        return np.zeros(0, np.int64)
    return np.unique(cKDTree(label_points).query(observed)[1])


def observed_graspness(image_shape: tuple[int, int],
                       observed: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
                       graspness: dict[int, np.ndarray],
                       label_points: dict[int, np.ndarray],
                       graspable_threshold: float) -> dict[str, np.ndarray]:
    """The ``_graspness.npz`` arrays (:mod:`kgdata.io.grasps`) from per-instance label values.

    image_shape: (H, W); observed: per instance its :func:`observed_points`; graspness and
    label_points: per instance (Np,) values and (Np, 3) camera-frame points.
    """
    graspness_map = np.full(image_shape, np.nan, np.float32)
    rows_all, points_all, values_all, ids_all, dist_all = [], [], [], [], []
    l_points, l_values, l_ids = [], [], []
    for inst_id in sorted(graspness):
        values, points = graspness[inst_id], label_points[inst_id]
        l_points.append(points)
        l_values.append(values)
        l_ids.append(np.full(len(values), inst_id, np.int32))
        rows, cols, seen = observed[inst_id]
        if not len(points) or not len(rows):
            continue
        value, distance = carry_to_observed(points, values, seen)
        graspness_map[rows, cols] = value
        rows_all.append(np.stack([rows, cols], axis=1))
        points_all.append(seen)
        values_all.append(value)
        ids_all.append(np.full(len(rows), inst_id, np.int32))
        dist_all.append(distance)

    def cat(parts: list[np.ndarray], dtype, width: int | None = None) -> np.ndarray:
        if parts:
            return np.concatenate(parts).astype(dtype)
        return np.zeros((0,) if width is None else (0, width), dtype)

    raw = cat(values_all, np.float32)
    pixels = cat(rows_all, np.int32, 2)
    normalised = normalise_graspness(raw)
    graspable = normalised > graspable_threshold
    normalised_map = np.full(image_shape, np.nan, np.float32)
    normalised_map[pixels[:, 0], pixels[:, 1]] = normalised
    graspable_map = np.zeros(image_shape, bool)
    graspable_map[pixels[:, 0], pixels[:, 1]] = graspable
    return {"label_points": cat(l_points, np.float32, 3),
            "label_graspness": cat(l_values, np.float32),
            "label_instance": cat(l_ids, np.int32), "pixels": pixels,
            "points": cat(points_all, np.float32, 3), "graspness": raw,
            "graspness_normalized": normalised, "graspable": graspable,
            "instance": cat(ids_all, np.int32), "distance": cat(dist_all, np.float32),
            "graspness_map": graspness_map, "graspness_normalized_map": normalised_map,
            "graspable_map": graspable_map,
            "graspable_threshold": np.float32(graspable_threshold)}


def normalise_graspness(values: np.ndarray) -> np.ndarray:
    """Min-max normalisation over a frame's observed points, as the public graspness
    implementation (GSNet) prepares its targets: (M,) -> (M,) float32 in [0, 1]; all zeros
    when every value is equal."""
    values = np.asarray(values, np.float32)
    if not len(values):
        return values
    low, span = float(values.min()), float(values.max() - values.min())
    return ((values - low) / span if span > 0 else np.zeros_like(values)).astype(np.float32)

"""One shard of the shard stage: its frames read one at a time and their samples streamed into
``<split>-<n:05d>.h5`` (:func:`kgdata.io.shards.write_shard`); see :mod:`kgdata.shard.stage`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import kgdata
from kgdata.batch.units import UnitResult
from kgdata.config import ShardConfig
from kgdata.errors import InputError
from kgdata.io import nocs
from kgdata.io.grasps import read_graspness
from kgdata.io.hashing import sha256_file
from kgdata.io.models import read_model
from kgdata.io.shard_schema import DEFAULT_SOURCE
from kgdata.io.shards import ShardPriors, write_shard
from kgdata.seeding import unit_rng
from kgdata.shard.samples import (
    model_subset,
    observed_sample,
    point_graspable,
    point_graspness,
)
from kgdata.stages import SHARD
from kgdata.verify.checks import frame_array_problems, meta_label_problems

STAGE = SHARD.name


@dataclass(frozen=True)
class SceneSource:
    """One scenes folder of a shard run.

    Attributes
    ----------
    name
        What the samples record as their ``source`` (and, in a run of several sources, the
        prefix of their keys).
    scenes_dir, grasps_dir
        Its frames and its ``<scene>/<frame>_graspness.npz``.
    weight
        Its share when sampling by source (:meth:`kgdata.io.shards.ShardReader.weighted_indices`).
    """

    name: str
    scenes_dir: Path
    grasps_dir: Path
    weight: float = 1.0


@dataclass(frozen=True)
class FrameRef:
    """The samples one shard takes from one frame of source ``source``."""

    scene: str
    frame: int
    inst_ids: tuple[int, ...]
    source: str = DEFAULT_SOURCE


@dataclass
class ShardUnit:
    """One shard to write (a work unit). ``tagged``: the run has sources other than the one
    default source, so samples record their source and their keys carry its name."""

    name: str
    split: str
    frames: tuple[FrameRef, ...]
    sources: dict[str, SceneSource]
    tagged: bool
    out_dir: Path
    priors: ShardPriors
    config: ShardConfig
    strict: bool = False
    models_dir: Path | None = None  # where the models lie, else as the labels say

    @property
    def capacity(self) -> int:
        return sum(len(f.inst_ids) for f in self.frames)


def sample_key(scene: str, frame: int, inst_id: int, source: str | None = None) -> str:
    """``"<scene>/<frame:04d>/<inst_id>"``, after ``"<source>/"`` when a source is given."""
    key = f"{scene}/{frame:04d}/{inst_id}"
    return key if source is None else f"{source}/{key}"


def read_graspness_maps(path: Path, shape: tuple[int, int]
                        ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The (H, W) ``graspness_map`` and ``graspable_map`` of a frame's ``_graspness.npz``
    (:mod:`kgdata.io.grasps`), or ``(None, None)`` without one."""
    if not path.is_file():
        return None, None
    data = read_graspness(path)
    maps = []
    for name in ("graspness_map", "graspable_map"):
        if name not in data:
            raise InputError(path, f"no {name} array")
        if data[name].shape != shape:
            raise InputError(path, f"{name} is {data[name].shape}, the frame is {shape}")
        maps.append(data[name])
    return maps[0], maps[1]


class _Models:
    """The model points of the instances a unit meets, read once each."""

    def __init__(self, scenes_dir: Path, count: int, models_dir: Path | None = None):
        self.scenes_dir, self.count, self.models_dir = scenes_dir, count, models_dir
        self.cache = {}

    def __call__(self, instance: nocs.NocsInstance) -> np.ndarray:
        if instance.model_path not in self.cache:
            folder = nocs.model_folder(self.scenes_dir, instance, self.models_dir)
            points = read_model(folder).points
            if len(points) < self.count:
                raise InputError(folder / "points.npy", f"{len(points)} points, fewer than "
                                 f"model_points = {self.count}")
            self.cache[instance.model_path] = model_subset(points, self.count)
        return self.cache[instance.model_path]


def frame_samples(unit: ShardUnit, ref: FrameRef, models: dict[str, _Models],
                  left_out: list[str]) -> list[dict[str, Any]]:
    """The samples of one frame (``ref.inst_ids``), as :func:`write_shard` takes them.

    Keys of instances with fewer than ``min_points`` valid pixels in their window go to
    ``left_out``. Raises :class:`InputError` naming the first file that cannot be used.
    """
    source = unit.sources[ref.source]
    config, scene_dir = unit.config, source.scenes_dir / ref.scene

    def path(suffix: str) -> Path:
        return nocs.frame_path(scene_dir, ref.frame, suffix)

    camera = nocs.read_scene_camera(scene_dir)
    intrinsics = tuple(float(camera[k]) for k in ("fx", "fy", "cx", "cy"))
    for kind in ("color", "depth", "mask", "coord"):
        if path(kind).is_file() and nocs.not_png(path(kind)):
            raise InputError(path(kind), "not a PNG file")
    color, depth = nocs.read_color(path("color")), nocs.read_depth(path("depth"))
    mask, coord = nocs.read_mask(path("mask")), nocs.read_coord(path("coord"))
    if not (color.shape[:2] == depth.shape == mask.shape == coord.shape[:2]):
        raise InputError(path("color"), "colour, depth, mask and coord differ in size")
    instances = nocs.read_label(path("label"))
    meta = nocs.read_meta(path("meta"))
    meta_ids = [row[0] for row in meta]
    labels = {i.inst_id: i for i in instances}
    unlisted = sorted(set(ref.inst_ids) - set(labels))
    if unlisted:
        raise InputError(path("label"), f"instances {unlisted} are no longer in the label")
    problems = (meta_label_problems(meta, instances)
                + frame_array_problems(depth, mask, coord, meta_ids, instances))
    if problems:
        raise InputError(scene_dir / f"{ref.frame:04d}_*", "; ".join(problems))
    graspness, graspable = read_graspness_maps(
        source.grasps_dir / ref.scene / f"{ref.frame:04d}_graspness.npz", mask.shape)
    samples = []
    for inst_id in ref.inst_ids:
        inst = labels[inst_id]
        key = sample_key(ref.scene, ref.frame, inst_id, ref.source if unit.tagged else None)
        observed = observed_sample(color, depth, mask, coord, inst_id, inst.bbox, intrinsics,
                                   unit_rng(config.seed, STAGE, key), config.crop,
                                   config.points, config.min_points, config.window_step,
                                   config.max_window)
        if observed is None:
            left_out.append(key)
            continue
        scale = inst.scale
        samples.append({
            **observed, "graspness": point_graspness(graspness, observed["pixels"]),
            "graspable": point_graspable(graspable, observed["pixels"]),
            "key": key, "scene": int(ref.scene), "frame": ref.frame, "inst_id": inst_id,
            "class_id": inst.class_id, "model_id": inst.model_id, "sRT": inst.sRT,
            "scale": scale, "size": inst.size, "metric_size": inst.size * scale,
            "bbox": inst.bbox, "intrinsics": intrinsics,
            "handle_visible": -1 if inst.handle_visible is None else int(inst.handle_visible),
            "model_key": inst.model_path, "model": models[ref.source](inst),
            **({"source": ref.source} if unit.tagged else {})})
    return samples


def frame_key(ref: FrameRef, tagged: bool) -> str:
    """``"<scene>/<frame:04d>"``, after ``"<source>/"`` in a run of several sources."""
    key = f"{ref.scene}/{ref.frame:04d}"
    return f"{ref.source}/{key}" if tagged else key


def write_one_shard(unit: ShardUnit) -> UnitResult:
    """Write one shard (a work unit); unreadable frames are left out and listed in ``info``
    (with ``unit.strict`` the first one fails the unit instead)."""
    models = {name: _Models(source.scenes_dir, unit.config.model_points, unit.models_dir)
              for name, source in unit.sources.items()}
    failed: list[dict[str, str]] = []
    left_out: list[str] = []

    per_source: dict[str, int] = {}

    def stream() -> Iterator[dict[str, Any]]:
        for ref in unit.frames:
            try:
                samples = frame_samples(unit, ref, models, left_out)
            except InputError as exc:
                if unit.strict:
                    raise
                failed.append({"key": frame_key(ref, unit.tagged), "path": exc.path,
                               "reason": exc.reason})
                continue
            per_source[ref.source] = per_source.get(ref.source, 0) + len(samples)
            yield from samples

    path = unit.out_dir / unit.name
    count = write_shard(path, stream(), unit.capacity, unit.config.crop, unit.config.points,
                        unit.priors, {"split": unit.split, "kgdata_version": kgdata.__version__,
                                      "options": unit.config.fingerprint()},
                        unit.config.compression, record_source=unit.tagged)
    info = {"split": unit.split, "count": count, "sha256": sha256_file(path),
            "bytes": path.stat().st_size,
            "scenes": sorted({frame_key(f, unit.tagged).rsplit("/", 1)[0] for f in unit.frames}),
            "failed_frames": failed, "left_out": left_out,
            **({"sources": {k: v for k, v in per_source.items() if v}} if unit.tagged else {})}
    return UnitResult(unit.name, "done", info=info)

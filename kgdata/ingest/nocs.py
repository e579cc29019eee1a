"""One released NOCS frame ingested into kgdata's frame layout (the ingest stage's unit).

Reads the frame as released (:mod:`kgdata.io.nocs_release`), finds each visible instance's
pose, and writes ``<out>/scenes/<scene:05d>/<frame:04d>_*`` as :mod:`kgdata.io.nocs` documents
them, so ``verify``, ``shard`` and the exports read it as they read a rendered frame:

- ``_color.png`` the colour image; ``_mask.png`` the R channel of the released mask, with the
  pixels of instances left out (below) set to 255; ``_coord.png`` the NOCS map (background 0);
  ``_depth.png`` the object depth: the released depth (CAMERA: ``G·256 + R``, 32000/32001 = 0;
  REAL: uint16 mm) on the mask's instances, 0 elsewhere; ``_composed.png`` the depth of the
  whole scene: CAMERA's ``camera_full_depths`` file, REAL's depth; a CAMERA frame without a
  composed depth gets its object depth there, with a warning.
- ``_meta.txt`` and ``_label.json``: the labelled instances (distractors included) in meta
  order, ``inst_id cls_id synset model_id`` (REAL: the category's synset and the model's
  name). Each label entry adds to :mod:`kgdata.io.nocs`'s keys ``pose_source``
  (``ground_truth``: NOCS's ``gts`` pose; ``umeyama``: the fit of :mod:`kgdata.ingest.fit`),
  ``size_source`` (``model``, ``ground_truth`` or ``nocs_map``: twice the largest |NOCS|
  value seen per axis, a lower bound on a partly seen object) and ``model_absent``: ``true``
  when the release holds no model of the instance, ``model_path`` then being ``""``; a
  trainer format that needs model points (SPD's, KGNet's) cannot use such an instance and
  says so (``kgdata shard`` refuses the run, naming the missing models).
- ``_ingest.json`` (after the label): ``format`` ("kgdata-ingest-record/1"), ``input_hash``,
  ``source`` (split, released scene and frame, the files read), per fitted instance its fit
  (pixels, inlier share, median residual in mm, and its difference from the ground truth
  where there is one), the instances left out with the reason, ``warnings``.

Poses: the ground truth where a ``gts`` pickle gives one (matched to the instance it
explains best, :func:`kgdata.ingest.fit.match_ground_truth`), else the RANSAC Umeyama fit.
An instance is left out (not labelled, its pixels background) when it has fewer than
``min_pixels`` pixels with depth, or, without ground truth, when the fit fails or its median
residual exceeds ``max_residual`` of its scale. A mug's ``handle_visible`` comes from the
ground truth where it has it, else from the NOCS map (:func:`kgdata.categories.mug_handle_visible`,
body radius from the model, else from the points seen).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import kgdata
from kgdata.batch.units import UnitResult
from kgdata.categories import SPD_ORDER, is_symmetric, mug_handle_visible
from kgdata.config import IngestNocsConfig
from kgdata.errors import InputError
from kgdata.geometry import backproject_pixels
from kgdata.ingest import STAGE
from kgdata.ingest.fit import (
    Fit,
    match_ground_truth,
    pose_difference,
    ransac_similarity,
)
from kgdata.io.atomic import write_json
from kgdata.io.hashing import input_hash
from kgdata.io.nocs import (
    BACKGROUND_ID,
    FRAME_SUFFIXES,
    NocsFrame,
    NocsInstance,
    frame_path,
    mask_bbox,
    read_color,
    read_coord,
    read_depth,
    read_mask,
    write_frame,
)
from kgdata.io.nocs_release import MetaRow, read_ground_truth, release_depth, release_meta
from kgdata.render.camera import Intrinsics
from kgdata.seeding import unit_rng

RECORD_FORMAT = "kgdata-ingest-record/1"
#: The released files of a frame that it cannot do without.
REQUIRED = ("color", "depth", "mask", "coord", "meta")


@dataclass
class IngestedInstance(NocsInstance):
    """A label entry of an ingested frame: :class:`NocsInstance` and where its pose, size and
    model came from (module docstring)."""

    pose_source: str = "umeyama"
    size_source: str = "nocs_map"
    model_absent: bool = True

    def to_json(self) -> dict[str, Any]:
        return {**super().to_json(), "pose_source": self.pose_source,
                "size_source": self.size_source, "model_absent": self.model_absent}


@dataclass(frozen=True)
class ModelRef:
    """A written model an instance points to: ``path`` relative to the scenes folder, its NOCS
    box ``size`` (3,) and ``body_radius`` (largest |z| of its vertices, for mug handles)."""

    path: str
    size: tuple[float, float, float]
    body_radius: float


@dataclass(frozen=True)
class FrameUnit:
    """One released frame to ingest.

    ``files``: suffix -> released path (``color depth mask coord meta``, ``composed`` and
    ``gt`` where released); ``models``: model_id -> its written model; ``payload``: what else
    the frame's input hash covers (version, options, where it goes).
    """

    key: str
    split: str
    real: bool
    source: str
    files: dict[str, Path]
    scene_dir: Path
    frame: int
    intrinsics: Intrinsics
    config: IngestNocsConfig
    models: dict[str, ModelRef]
    payload: dict[str, Any]

    def input_hash(self) -> str:
        """Hash of the payload and of the bytes of the released files there are."""
        return input_hash(self.payload, [self.files[k] for k in sorted(self.files)
                                         if self.files[k].is_file()])


def record_path(scene_dir: Path, frame: int) -> Path:
    """``<scene_dir>/<frame:04d>_ingest.json``."""
    return Path(scene_dir) / f"{frame:04d}_ingest.json"


def read_record(scene_dir: Path, frame: int) -> dict | None:
    """The ``_ingest.json`` of a frame, or ``None``."""
    try:
        return json.loads(record_path(scene_dir, frame).read_text("utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def frame_is_current(scene_dir: Path, frame: int, input_hash: str) -> dict | None:
    """The record of a frame whose files are all written from inputs of ``input_hash``."""
    record = read_record(scene_dir, frame)
    if record is None or record.get("input_hash") != input_hash:
        return None
    if not all(frame_path(scene_dir, frame, s).is_file() for s in FRAME_SUFFIXES):
        return None
    return record


def check_sizes(images: dict[str, np.ndarray], files: dict[str, Path],
                intrinsics: Intrinsics) -> None:
    """Every image the colour image's size, and that the camera's.

    Raises
    ------
    InputError
        Naming the first file whose size differs.
    """
    height, width = images["color"].shape[:2]
    if (height, width) != (intrinsics.height, intrinsics.width):
        raise InputError(files["color"], f"colour image is {width}x{height}, the released "
                         f"camera is {intrinsics.width}x{intrinsics.height}")
    for suffix, image in images.items():
        if image.shape[:2] != (height, width):
            raise InputError(files[suffix], f"{suffix} is {image.shape[1]}x{image.shape[0]}, "
                             f"the colour image is {width}x{height}")


def read_release_frame(unit: FrameUnit) -> tuple[dict[str, np.ndarray], list[MetaRow]]:
    """The released arrays of a frame: ``color`` (H, W, 3) uint8 RGB, ``depth`` (H, W) uint16
    mm, ``mask`` (H, W) uint8, ``coord`` (H, W, 3) float32 NOCS, ``composed`` (H, W) uint16 mm
    where released; and its meta rows.

    Raises
    ------
    InputError
        A missing or undecodable file, images of different sizes, a bad meta line, a mask id
        without a meta line.
    """
    files = unit.files
    for suffix in REQUIRED:
        if not files[suffix].is_file():
            raise InputError(files[suffix], f"missing (the frame's {suffix} file)")
    images = {"color": read_color(files["color"]), "depth": release_depth(files["depth"]),
              "mask": read_mask(files["mask"]), "coord": read_coord(files["coord"])}
    if "composed" in files:
        images["composed"] = read_depth(files["composed"])
    check_sizes(images, files, unit.intrinsics)
    if unit.real:
        images["composed"] = images["depth"]  # REAL's depth is the whole scene's
    meta = release_meta(files["meta"], unit.real)
    stray = sorted(set(np.unique(images["mask"]).tolist()) - {BACKGROUND_ID}
                   - {row.inst_id for row in meta})
    if stray:
        raise InputError(files["mask"], f"mask ids {stray} have no line in "
                         f"{files['meta'].name}")
    return images, meta


def instance_points(mask: np.ndarray, depth: np.ndarray, coord: np.ndarray, inst_id: int,
                    intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """An instance's NOCS points and camera points (both (N, 3) float64; m) at its pixels with
    depth; mask (H, W) uint8, depth (H, W) uint16 mm, coord (H, W, 3) float32."""
    rows, cols = np.nonzero((mask == inst_id) & (depth > 0))
    z = depth[rows, cols].astype(np.float64) / 1000.0
    points = backproject_pixels(rows, cols, z, intrinsics.fx, intrinsics.fy, intrinsics.cx,
                                intrinsics.cy)
    return coord[rows, cols].astype(np.float64), points


def category_of(row: MetaRow) -> str:
    """The NOCS category name of a meta row (``distractor`` for class 0)."""
    return SPD_ORDER[row.class_id - 1] if row.class_id else "distractor"


def ingest_frame(unit: FrameUnit) -> UnitResult:
    """Ingest one released frame (module docstring): ``skipped`` when its files are current,
    ``failed`` naming the file at fault, else ``done`` with the per-instance figures."""
    scene_dir, frame, digest = unit.scene_dir, unit.frame, unit.input_hash()
    record = frame_is_current(scene_dir, frame, digest)
    if record is not None:
        return UnitResult(unit.key, "skipped", warnings=record["warnings"],
                          info={"instances": record["instances"], "left_out": record["left_out"]})
    frame_path(scene_dir, frame, "label").unlink(missing_ok=True)
    record_path(scene_dir, frame).unlink(missing_ok=True)
    images, meta = read_release_frame(unit)
    ground_truth = read_ground_truth(unit.files["gt"]) if "gt" in unit.files else None
    mask, coord = images["mask"], images["coord"]
    fit_depth = images.get("composed", images["depth"])
    visible = set(np.unique(mask).tolist())
    config, warnings = unit.config, []
    candidates, left_out = [], []
    for row in meta:
        if row.inst_id not in visible:
            continue
        source, target = instance_points(mask, fit_depth, coord, row.inst_id, unit.intrinsics)
        if len(source) < config.min_pixels:
            left_out.append({"inst_id": row.inst_id, "reason": f"{len(source)} pixels with "
                             f"depth, fewer than min_pixels = {config.min_pixels}"})
            continue
        candidates.append((row, source, target))
    matched = {}
    if ground_truth is not None:
        matched = match_ground_truth([(r.class_id, s, t) for r, s, t in candidates],
                                     ground_truth["gt_RTs"], ground_truth.get("gt_class_ids"))
    instances, figures = [], []
    for place, (row, source, target) in enumerate(candidates):
        category = category_of(row)
        fit = ransac_similarity(source, target,
                                unit_rng(config.seed, STAGE, f"{unit.key}/{row.inst_id}"),
                                config.min_inliers)
        gt_row = matched.get(place)
        figure: dict[str, Any] = {"inst_id": row.inst_id, "category": category,
                                  "pixels": len(source)}
        if fit is not None:
            figure.update(inlier_share=round(fit.inlier_share, 6),
                          residual_mm=round(fit.residual * 1000.0, 4))
        if gt_row is None:
            problem = fit_problem(fit, config)
            if problem is not None:
                left_out.append({"inst_id": row.inst_id, "reason": problem})
                continue
        model = unit.models.get(row.model_id) if row.class_id else None
        instance = labelled_instance(row, category, source, fit, gt_row, ground_truth, model)
        if gt_row is not None and fit is not None:
            symmetric = is_symmetric(category) or instance.handle_visible is False
            figure["fit_vs_ground_truth"] = {
                k: round(v, 6) for k, v in pose_difference(instance.sRT, fit.sRT,
                                                            symmetric).items()}
        figure.update(pose_source=instance.pose_source, model_absent=instance.model_absent)
        instances.append(instance)
        figures.append(figure)
    if not instances:
        raise InputError(unit.files["mask"], "no instance could be labelled: "
                         + "; ".join(f"{i['inst_id']}: {i['reason']}" for i in left_out))
    if "composed" not in images:
        warnings.append(f"{unit.key}: no composed depth released; _composed.png holds the "
                        "object depth only")
    write_frame(scene_dir, frame, ingested_frame(images, instances))
    for gone in left_out:
        warnings.append(f"{unit.key}: instance {gone['inst_id']} left out: {gone['reason']}")
    write_json(record_path(scene_dir, frame), {
        "format": RECORD_FORMAT, "input_hash": digest,
        "source": {"split": unit.split, "frame": unit.source,
                   "files": {k: v.name for k, v in sorted(unit.files.items())}},
        "instances": figures, "left_out": left_out, "warnings": warnings,
        "kgdata_version": kgdata.__version__})
    return UnitResult(unit.key, "done", warnings=warnings,
                      info={"instances": figures, "left_out": left_out})


def fit_problem(fit: Fit | None, config: IngestNocsConfig) -> str | None:
    """Why a fit cannot label an instance (no ground truth), or ``None`` when it can."""
    if fit is None:
        return f"no fit: fewer than {config.min_inliers:.0%} of the points agree on a pose"
    if fit.residual > config.max_residual * fit.scale:
        return (f"poor fit: median residual {fit.residual * 1000:.1f} mm, over "
                f"{config.max_residual:.0%} of its {fit.scale * 100:.1f} cm scale")
    return None


def labelled_instance(row: MetaRow, category: str, nocs_points: np.ndarray, fit: Fit | None,
                      gt_row: int | None, ground_truth: dict | None, model: ModelRef | None,
                      ) -> IngestedInstance:
    """The label entry of one instance (pose, size and handle as the module docstring says;
    ``visible_px`` and ``bbox`` are set by :func:`ingested_frame`)."""
    if gt_row is not None:
        srt, pose_source = ground_truth["gt_RTs"][gt_row], "ground_truth"
    else:
        srt, pose_source = fit.sRT, "umeyama"
    if model is not None:
        size, size_source = np.asarray(model.size, float), "model"
    elif gt_row is not None and "gt_scales" in ground_truth:
        size, size_source = ground_truth["gt_scales"][gt_row], "ground_truth"
    else:
        size, size_source = 2.0 * np.abs(nocs_points).max(axis=0), "nocs_map"
    handle = None
    if category == "mug":
        if gt_row is not None and "handle_visibility" in ground_truth:
            handle = bool(ground_truth["handle_visibility"][gt_row])
        else:
            radius = model.body_radius if model else float(np.abs(nocs_points[:, 2]).max())
            handle = mug_handle_visible(nocs_points, radius)
    return IngestedInstance(
        inst_id=row.inst_id, class_id=row.class_id, category=category, synset=row.synset,
        model_id=row.model_id, sRT=np.asarray(srt, float), size=np.asarray(size, float),
        handle_visible=handle, model_path=model.path if model else "",
        pose_source=pose_source, size_source=size_source, model_absent=model is None)


def ingested_frame(images: dict[str, np.ndarray], instances: list[IngestedInstance],
                   ) -> NocsFrame:
    """The frame to write: the mask keeps the labelled instances only, the object depth is the
    depth on them, the composed depth the scene's (module docstring); ``visible_px`` and
    ``bbox`` of each instance from the written mask."""
    labelled = np.zeros(256, bool)
    labelled[[i.inst_id for i in instances]] = True
    mask = np.where(labelled[images["mask"]], images["mask"], BACKGROUND_ID).astype(np.uint8)
    on_objects = mask != BACKGROUND_ID
    depth = np.where(on_objects, images["depth"], 0).astype(np.uint16)
    composed = images.get("composed", depth)
    for instance in instances:
        where = mask == instance.inst_id
        instance.visible_px, instance.bbox = int(where.sum()), mask_bbox(where)
    return NocsFrame(images["color"], depth, composed, mask, images["coord"], instances)

"""The checks of one frame of a NOCS-format dataset (``kgdata verify``; the stage that runs them
over a dataset: :mod:`kgdata.verify.stage`).

Per frame: every file present and decodable with the documented encodings
(:mod:`kgdata.io.nocs`), all images of one size, mask ids listed in ``_meta.txt``, the label
consistent with the meta (ids, classes, models, visible pixels, 2D boxes), object depth equal
to the composed depth on the objects, and per instance with at least ``min_pixels`` pixels the
pose recovered by Umeyama alignment of the NOCS map to the back-projected depth agreeing with
the stored sRT: rotation error (symmetric classes: angle between the y axes), translation
error, relative scale error and the 3D IoU of the posed boxes (axis-aligned boxes of the posed
corners in the camera frame, as NOCS's ``compute_3d_iou``, without its ``axis=0`` bug;
symmetric classes: best over rotations about y).

A frame is any ``<frame:04d>_<kind>`` file stem, whatever files it has: a frame missing its
colour, depth, mask, coord or meta is reported, and so is one missing its ``_label.json`` in a
scene whose other frames have one (kgdata's output). Frames of scenes without any label (the
released NOCS data) get the format checks only. The cheap checks of one frame's arrays
(:func:`frame_array_problems`: mask ids in the meta, depth under every visible instance, NOCS
values inside the instance's box and smooth) are shared with ``kgdata shard``, which refuses
frames that fail them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kgdata.categories import is_symmetric
from kgdata.config import VerifyConfig
from kgdata.errors import InputError
from kgdata.geometry import rotation_about_y, transform_points, umeyama
from kgdata.io import nocs
from kgdata.render.camera import Intrinsics, backproject
from kgdata.render.sheet import box_corners

#: Intrinsics of the NOCS data (CAMERA and REAL275), for folders without ``scene_camera.json``.
NOCS_INTRINSICS = {
    "camera": Intrinsics(577.5, 577.5, 319.5, 239.5, 640, 480),
    "real": Intrinsics(591.0125, 590.16775, 322.525, 244.11084, 640, 480),
}


#: NOCS sanity: share of an instance's pixels allowed outside its box (+ ``NOCS_BOX_MARGIN``),
#: and the largest median step between neighbouring pixels of one instance (rendered NOCS maps
#: change by about 1 / the object's size in pixels; noise by about 1/3).
NOCS_OUTSIDE_SHARE = 0.02
NOCS_BOX_MARGIN = 0.02
NOCS_MAX_MEDIAN_STEP = 0.08


def nocs_problems(coord: np.ndarray, where: np.ndarray, size: np.ndarray | None) -> list[str]:
    """Problems of one instance's NOCS values.

    coord: (H, W, 3) float32 canonical coordinates; where: (H, W) bool its pixels; size: (3,)
    its NOCS box extents (diagonal 1), or ``None`` for the unit cube.
    """
    problems = []
    values = coord[where]
    if not len(values):
        return problems
    half = 0.5 * (np.ones(3) if size is None else np.asarray(size, float)) + NOCS_BOX_MARGIN
    outside = float(np.mean(np.any(np.abs(values) > half, axis=1)))
    if outside > NOCS_OUTSIDE_SHARE:
        problems.append(f"{outside:.0%} of its NOCS values lie outside its box")
    steps = []
    for axis in (0, 1):
        both = where & np.roll(where, -1, axis=axis)
        if axis == 0:
            both[-1, :] = False
        else:
            both[:, -1] = False
        if both.any():
            diff = np.abs(np.roll(coord, -1, axis=axis)[both] - coord[both]).max(axis=1)
            steps.append(diff)
    if steps:
        median = float(np.median(np.concatenate(steps)))
        if median > NOCS_MAX_MEDIAN_STEP:
            problems.append(f"noisy NOCS map (median step {median:.3f} between neighbouring "
                            "pixels)")
    return problems


def frame_array_problems(depth: np.ndarray, mask: np.ndarray, coord: np.ndarray,
                         meta_ids: list[int],
                         instances: list[nocs.NocsInstance] | None = None) -> list[str]:
    """The cheap checks of one frame's arrays (shared by ``verify`` and ``shard``).

    depth: (H, W) uint16 mm; mask: (H, W) uint8 ids (255 background); coord: (H, W, 3)
    float32 NOCS; meta_ids: ids of ``_meta.txt``; instances: the label's, for NOCS box sizes.
    """
    problems = []
    present = set(np.unique(mask).tolist()) - {nocs.BACKGROUND_ID}
    stray = sorted(present - set(meta_ids))
    if stray:
        problems.append(f"mask ids {stray} are not in meta.txt")
    sizes = {i.inst_id: i.size for i in instances or []}
    classes = {i.inst_id: i.class_id for i in instances or []}
    for inst_id in sorted(present & set(meta_ids)):
        where = mask == inst_id
        if not (depth[where] > 0).any():
            problems.append(f"instance {inst_id}: depth is 0 under all its {int(where.sum())} "
                            "visible pixels")
        if instances is not None and classes.get(inst_id, 0) == 0:
            continue  # distractors carry no NOCS map
        problems += [f"instance {inst_id}: {p}"
                     for p in nocs_problems(coord, where, sizes.get(inst_id))]
    return problems


@dataclass
class FrameCheck:
    """The outcome of one frame: ``problems`` is empty when it passed."""

    frame: str
    problems: list[str] = field(default_factory=list)
    instances: list[dict] = field(default_factory=list)


def meta_label_problems(meta: list[tuple], instances: list[nocs.NocsInstance]) -> list[str]:
    """What makes a frame's ``_meta.txt`` and its label disagree: repeated instance ids, or
    rows whose (inst_id, class_id, model_id) differ from the label's instances in order.

    meta: rows of :func:`kgdata.io.nocs.read_meta`; instances: the label's.
    """
    problems = []
    meta_ids = [row[0] for row in meta]
    if len(set(meta_ids)) != len(meta_ids):
        problems.append(f"meta.txt repeats instance ids: {meta_ids}")
    listed = [(r[0], r[1], r[3]) for r in meta]
    labelled = [(i.inst_id, i.class_id, i.model_id) for i in instances]
    if listed != labelled:
        problems.append(f"label {labelled} does not match meta.txt {listed}")
    return problems


def robust_umeyama(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray,
                                                                    np.ndarray]:
    """:func:`umeyama`, refitted once without the points whose residual exceeds
    max(3 × median, 2 mm) (edge pixels, depth noise)."""
    scale, rotation, translation = umeyama(source, target)
    residual = np.linalg.norm(target - (scale * source @ rotation.T + translation), axis=1)
    keep = residual <= max(3.0 * float(np.median(residual)), 0.002)
    if 3 <= keep.sum() < len(source):
        scale, rotation, translation = umeyama(source[keep], target[keep])
    return scale, rotation, translation


def rotation_error_deg(r_true: np.ndarray, r_est: np.ndarray, symmetric: bool) -> float:
    """Angle between two rotations (symmetric about y: between their y axes), degrees."""
    if symmetric:
        cosine = float(r_true[:, 1] @ r_est[:, 1])
    else:
        cosine = (float(np.trace(r_true.T @ r_est)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def box_iou(srt_a: np.ndarray, srt_b: np.ndarray, size: np.ndarray) -> float:
    """IoU of the camera-frame axis-aligned boxes of the posed corners of a box ``size``."""
    corners = box_corners(size)
    a, b = transform_points(srt_a, corners), transform_points(srt_b, corners)
    lo = np.maximum(a.min(axis=0), b.min(axis=0))
    hi = np.minimum(a.max(axis=0), b.max(axis=0))
    inter = float(np.prod(np.clip(hi - lo, 0.0, None)))
    union = float(np.prod(np.ptp(a, axis=0)) + np.prod(np.ptp(b, axis=0))) - inter
    return inter / union if union > 0 else 0.0


def iou_3d(srt_true: np.ndarray, srt_est: np.ndarray, size: np.ndarray, symmetric: bool,
           steps: int = 36) -> float:
    """3D IoU of two sRT poses of a box of NOCS extents ``size`` (3,); symmetric classes take
    the best over ``steps`` rotations of the estimate about its y axis."""
    if not symmetric:
        return box_iou(srt_true, srt_est, size)
    best = 0.0
    for angle in np.linspace(0.0, 2 * np.pi, steps, endpoint=False):
        turn = np.eye(4)
        turn[:3, :3] = rotation_about_y(angle)
        best = max(best, box_iou(srt_true, srt_est @ turn, size))
    return best


def check_pose(instance: nocs.NocsInstance, coord: np.ndarray, points: np.ndarray,
               where: np.ndarray, config: VerifyConfig) -> dict:
    """Recover the pose of one instance and compare it with the stored sRT.

    coord, points: (H, W, 3) NOCS map and back-projected depth; where: (H, W) bool pixels of
    the instance with depth.
    """
    scale, rotation, translation = robust_umeyama(coord[where].astype(np.float64),
                                                  points[where].astype(np.float64))
    estimate = np.eye(4)
    estimate[:3, :3], estimate[:3, 3] = scale * rotation, translation
    true_scale = instance.scale
    symmetric = (is_symmetric(instance.category)
                 or (instance.category == "mug" and instance.handle_visible is False))
    result = {
        "inst_id": instance.inst_id, "category": instance.category, "pixels": int(where.sum()),
        "rotation_deg": rotation_error_deg(instance.sRT[:3, :3] / true_scale, rotation,
                                           symmetric),
        "translation_cm": float(np.linalg.norm(translation - instance.sRT[:3, 3]) * 100.0),
        "scale_error": abs(scale / true_scale - 1.0),
        "iou": iou_3d(instance.sRT, estimate, instance.size, symmetric),
        "symmetric": symmetric,
    }
    result["ok"] = bool(result["rotation_deg"] <= config.max_rotation
                        and result["translation_cm"] <= config.max_translation
                        and result["scale_error"] <= config.max_scale
                        and result["iou"] >= config.min_iou)
    return result


def verify_frame(scene_dir: Path, frame: int, intrinsics: Intrinsics, config: VerifyConfig,
                 labelled: bool | None = None) -> FrameCheck:
    """All checks of one frame (never raises for bad files: they become problems)."""
    check = FrameCheck(f"{Path(scene_dir).name}/{frame:04d}")
    if labelled is None:
        labelled = nocs.scene_has_labels(scene_dir)
    missing = nocs.missing_files(scene_dir, frame, labelled)
    if missing:
        check.problems.append(f"incomplete frame: missing {', '.join(missing)}")
    for kind in ("color", "depth", "composed", "mask", "coord"):
        path = nocs.frame_path(scene_dir, frame, kind)
        if path.is_file() and nocs.not_png(path):
            check.problems.append(f"{path.name} is not a PNG file")
    if check.problems:
        return check
    images = {}
    readers = {"color": nocs.read_color, "depth": nocs.read_depth, "mask": nocs.read_mask,
               "coord": nocs.read_coord}
    for suffix, reader in readers.items():
        try:
            images[suffix] = reader(nocs.frame_path(scene_dir, frame, suffix))
        except InputError as exc:
            check.problems.append(f"{suffix}: {exc.reason}")
    composed_path = nocs.frame_path(scene_dir, frame, "composed")
    if composed_path.is_file():
        try:
            images["composed"] = nocs.read_depth(composed_path)
        except InputError as exc:
            check.problems.append(f"composed: {exc.reason}")
    try:
        meta = nocs.read_meta(nocs.frame_path(scene_dir, frame, "meta"))
    except InputError as exc:
        check.problems.append(f"meta: {exc.reason}")
        meta = None
    if check.problems:
        return check
    sizes = {k: v.shape[:2] for k, v in images.items()}
    if len(set(sizes.values())) != 1 or (intrinsics.height, intrinsics.width) not in set(
            sizes.values()):
        check.problems.append(f"image sizes differ: {sizes} (camera "
                              f"{intrinsics.width}x{intrinsics.height})")
        return check
    mask = images["mask"]
    meta_ids = [row[0] for row in meta]
    label_path = nocs.frame_path(scene_dir, frame, "label")
    instances = None
    if label_path.is_file():
        try:
            instances = nocs.read_label(label_path)
        except InputError as exc:
            check.problems.append(f"label: {exc.reason}")
            return check
    check.problems += frame_array_problems(images["depth"], mask, images["coord"], meta_ids,
                                           instances)
    if "composed" in images:
        on_objects = (mask != nocs.BACKGROUND_ID) & (images["depth"] > 0)
        if not np.array_equal(images["depth"][on_objects], images["composed"][on_objects]):
            check.problems.append("object depth differs from the composed depth on the objects")
    if instances is None:
        if len(set(meta_ids)) != len(meta_ids):
            check.problems.append(f"meta.txt repeats instance ids: {meta_ids}")
        return check
    disagreements = meta_label_problems(meta, instances)
    if disagreements:
        check.problems += disagreements
        return check
    points = backproject(images["depth"].astype(np.float32) / 1000.0, intrinsics)
    for instance in instances:
        where = mask == instance.inst_id
        if int(where.sum()) != instance.visible_px:
            check.problems.append(f"instance {instance.inst_id}: label says "
                                  f"{instance.visible_px} visible px, mask has {int(where.sum())}")
        if where.any() and nocs.mask_bbox(where) != instance.bbox:
            check.problems.append(f"instance {instance.inst_id}: bbox {instance.bbox} != mask "
                                  f"bbox {nocs.mask_bbox(where)}")
        with_depth = where & (images["depth"] > 0)
        if with_depth.sum() < config.min_pixels:
            continue
        result = check_pose(instance, images["coord"], points, with_depth, config)
        check.instances.append(result)
        if not result["ok"]:
            check.problems.append(
                f"instance {instance.inst_id} ({instance.category}): pose from NOCS + depth is "
                f"off by {result['rotation_deg']:.2f} deg, {result['translation_cm']:.2f} cm, "
                f"scale {result['scale_error']:.1%}, IoU {result['iou']:.3f}")
    return check


def scene_intrinsics(scene_dir: Path, fallback: str | None) -> Intrinsics:
    """Intrinsics from ``scene_camera.json``, else the named NOCS set (``camera``/``real``)."""
    if (Path(scene_dir) / "scene_camera.json").is_file() or fallback is None:
        return Intrinsics.from_json(nocs.read_scene_camera(scene_dir),
                                    Path(scene_dir) / "scene_camera.json")
    return NOCS_INTRINSICS[fallback]

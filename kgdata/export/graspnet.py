"""``kgdata export graspnet``: a run's frames, models and grasp labels in GraspNet-1Billion's
layout, the one graspnetAPI and GraspNet-style trainers (graspnet-baseline, graspness) read.

GraspNet's objects stay put within a scene while the camera moves (256 annotations of one
arrangement, one collision label per scene); kgdata places its objects anew in every frame, so
**every kgdata frame becomes one GraspNet scene**, the frame as annotation 0000 and repeated
as 0001..0255 by hard links (option ``annotations``, default 256: graspnetAPI's ``GraspNet``
and ``GraspNetEval`` read 256 per scene; ``export.json`` records the count); their fixed
scene-id splits (train = scenes 0-99 ...) must be replaced by the exported list
(``split='custom'``). graspnetAPI decodes only the grid 300 views x 12 angles x 4 depths: labels
of another grid are refused before anything is written, unless ``any_grid`` (for kgdata's
own readers).

Layout of ``<out>``::

    scenes/scene_<n:04d>/
        object_id_list.txt        the scene's object ids (below), one per line
        rs_wrt_kn.npy             (4, 4) identity (one camera)
        <camera>/                 ``realsense`` by default (option)
            rgb/0000.png          kgdata's colour image (cv2 BGR on disk, as GraspNet's)
            depth/0000.png        kgdata's composed depth (objects and table), uint16 mm
            label/0000.png        segmentation: 0 background, object id + 1 (uint8; uint16
                                  beyond 254 objects)
            meta/0000.mat         ``poses`` (3, 4, N) object -> camera (metres), ``intrinsic_
                                  matrix`` (3, 3), ``factor_depth`` [[1000]], ``cls_indexes``
                                  (1, N) object id + 1, in ``object_id_list`` order
            annotations/0000.xml  ``<scene><obj><obj_id/><obj_name/><obj_path/><pos_in_world/>
                                  <ori_in_world/></obj>...``: the same poses (world = this
                                  camera; quaternion w x y z)
            camK.npy              (3, 3) intrinsics
            camera_poses.npy      (A, 4, 4) identity (each annotation's camera in world)
            cam0_wrt_table.npy    (4, 4) camera -> table frame (z up, origin on the plane)
    models/<obj:03d>/             the metric mesh (NOCS mesh times the instance's metric
                                  diagonal), the frame of its grasp labels:
        textured.obj              the mesh (dex-net's ``ObjFile`` reads it)
        nontextured.ply           the mesh's faces over dense points: its vertices, then
                                  points on its triangles, every surface point within
                                  ``MODEL_POINT_COVER`` of one (no face uses them; graspnetAPI
                                  reads the vertices as the object's point cloud)
        textured.sdf              signed distance grid of the mesh, negative inside
                                  (:mod:`kgdata.io.sdf`, SDFGen's text format), ``SDF_CELLS``
                                  nodes along its longest side, at most ``SDF_MIN_SPACING``
                                  apart, ``SDF_PADDING`` nodes beyond its box
    grasp_label/<obj:03d>_labels.npz   kgdata's object label (the same ``points``, ``offsets``,
                                  ``collision``, ``scores`` layout), linked or copied; a valid
                                  candidate that graspnetAPI's evaluation would reject is
                                  marked colliding (the file rewritten): empty (fewer than 10
                                  of its 8 mm voxel points of nontextured.ply between the
                                  fingers), or a jaw meeting the mesh less than the SDF's
                                  spacing before the centre of its path (dex-net finds no
                                  contact there)
    collision_label/scene_<n:04d>/collision_labels.npz   ``arr_i`` (Np_i, V, A, D) bool: the
                                  scene collisions of the scene's i-th object (object_id_list
                                  order), from ``kgdata grasp scenes``, or its grasp_label's
                                  ``collision`` (graspnetAPI reads only these)
    graspness/scene_<n:04d>/<camera>/0000.npy   (N, 1) float32 graspness of the points
                                  ``depth > 0`` in row-major pixel order (0 off the objects;
                                  a loader that masks further must apply its mask to both):
                                  the frame's min-max normalised graspness (GSNet's targets,
                                  ``graspness_normalized_map``), the raw s_i where the scene
                                  labels have no normalised map
    export.json                   written last: source folders, options, ``scenes`` {scene:
                                  source frame}, ``objects`` {id: model key}, ``grid``,
                                  ``annotations``, ``files``, ``warnings``

Object ids: one per (model, occurrence in a frame), so a frame that shows one model twice
gets two objects; sorted by model key. Grasp decoding (graspnetAPI ``loadGrasp``): candidate
(i, v, a, d) of object o has centre ``poses[o] @ points[i]``, rotation ``poses[o].R @
batch_viewpoint_params_to_matrix(-generate_views(V)[v], offsets[..., 0])``, depth and width
``offsets[..., 1:]``, score ``1.1 - scores`` where ``0 < scores`` and no collision. Every
check runs before the first file is written; the export is renamed into place at the end.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io
import trimesh
from scipy.spatial.transform import Rotation

from kgdata.batch.units import UnitResult
from kgdata.config import GraspNetExportConfig
from kgdata.errors import InputError
from kgdata.export.common import ExportError, place_file, scenes_folder
from kgdata.grasp.candidates import grasp_rotations
from kgdata.grasp.objects import label_path
from kgdata.io import nocs
from kgdata.io.atomic import write_bytes, write_npy, write_text
from kgdata.io.grasps import (
    LABEL_ARRAYS,
    is_graspnet_label_folder,
    iter_label_blocks,
    iter_member_blocks,
    label_grid,
    label_identity_problem,
    read_graspness,
    read_label_record,
)
from kgdata.io.models import read_meta, read_model
from kgdata.io.npz import Streamed, write_npz
from kgdata.io.sdf import write_sdf
from kgdata.mesh.distance_field import surface_lattice

EXPORT_FORMAT = "kgdata-export-graspnet/1"
ANNOTATION = 0


@dataclass
class SceneObject:
    """One labelled instance of a frame."""

    inst_id: int
    key: str  # model key <category>/<instance>
    occurrence: int
    pose: np.ndarray  # (4, 4) metric object -> camera
    labels: Path
    model: Path
    obj_id: int = -1


@dataclass
class FramePlan:
    scene: str
    frame: int
    objects: list[SceneObject]
    background_ids: list[int]
    collision: Path
    graspness: Path

    @property
    def key(self) -> str:
        return f"{self.scene}/{self.frame:04d}"


def _instance_key(inst: nocs.NocsInstance) -> str:
    path = Path(inst.model_path)
    return f"{path.parent.name}/{path.name}"


def plan_export(run: Path, config: GraspNetExportConfig, labels_dir: Path | None = None,
                graspness_dir: Path | None = None) -> tuple[list[FramePlan], dict, dict]:
    """Check the run and decide every exported file (nothing is written).

    Returns the frames, the objects ``{obj_id: (model key, label file, model folder)}`` and
    the grid ``{"views", "angles", "depths"}`` shared by every label.

    Raises
    ------
    InputError, ExportError
        No scenes, no object labels or no scene labels (missing stages), an incomplete frame,
        an instance without labels (unless ``unlabelled`` is "background"), an instance
        rendered at another size than labelled, labels of different grids.
    """
    run = Path(run)
    scenes_dir = scenes_folder(run)
    labels_dir = Path(labels_dir) if labels_dir else run / "grasps"
    graspness_dir = Path(graspness_dir) if graspness_dir else run / "graspness"
    for folder, stage in ((labels_dir, "grasp objects"), (graspness_dir, "grasp scenes")):
        if not folder.is_dir():
            raise InputError(folder, f"missing: the {stage} stage has not run (run kgdata "
                             f"{stage} first, or name its output folder)")
    if is_graspnet_label_folder(labels_dir):
        raise InputError(labels_dir, "a GraspNet layout's grasp_label folder, not the output of "
                         "kgdata grasp objects: name that folder with --labels")
    frames: list[FramePlan] = []
    grids: dict[tuple, str] = {}
    for scene_dir in nocs.scene_dirs(scenes_dir):
        for frame in nocs.frame_indices(scene_dir):
            for suffix in ("color", "composed", "mask", "label"):
                if not nocs.frame_path(scene_dir, frame, suffix).is_file():
                    raise InputError(nocs.frame_path(scene_dir, frame, suffix),
                                     "missing: the frame is incomplete")
            collision = graspness_dir / scene_dir.name / f"{frame:04d}_collision.npz"
            graspness = graspness_dir / scene_dir.name / f"{frame:04d}_graspness.npz"
            for path in (collision, graspness):
                if not path.is_file():
                    raise InputError(path, "missing: kgdata grasp scenes has not labelled this "
                                     "frame")
            objects, background, seen = [], [], {}
            for inst in nocs.read_label(nocs.frame_path(scene_dir, frame, "label")):
                key = _instance_key(inst)
                labels = label_path(labels_dir, key)
                record = read_label_record(labels) if labels.is_file() else None
                if record is None:
                    if config.unlabelled == "error":
                        raise ExportError(
                            f"{scene_dir.name}/{frame:04d}: instance {inst.inst_id} ({key}) has "
                            f"no grasp labels in {labels_dir}; label it with kgdata grasp "
                            "objects, or export with --unlabelled background")
                    background.append(inst.inst_id)
                    continue
                folder = nocs.model_folder(scenes_dir, inst)
                problem = label_identity_problem(labels, record, key, folder,
                                                 (read_meta(folder) or {}).get("input_hash"))
                if problem:
                    raise ExportError(f"{nocs.frame_path(scene_dir, frame, 'label')}: {problem}")
                ratio = inst.scale / float(record["metric_diagonal"])
                if abs(ratio - 1) > config.scale_tolerance:
                    raise ExportError(
                        f"{scene_dir.name}/{frame:04d}: {key} is rendered at {inst.scale:.4f} m "
                        f"but labelled at {record['metric_diagonal']:.4f} m; GraspNet objects "
                        "have one size (render with size_jitter = 0)")
                grids.setdefault(label_grid(labels)[1:], str(labels))
                pose = np.eye(4)
                pose[:3, :3] = inst.sRT[:3, :3] / inst.scale
                pose[:3, 3] = inst.sRT[:3, 3]
                seen[key] = seen.get(key, -1) + 1
                objects.append(SceneObject(inst.inst_id, key, seen[key], pose, labels,
                                           folder))
            frames.append(FramePlan(scene_dir.name, frame, objects, background, collision,
                                    graspness))
    if not frames:
        raise InputError(scenes_dir, "no frames in the scene folders")
    if len(grids) > 1:
        raise ExportError(f"grasp labels of different grids {sorted(grids)} (e.g. "
                          f"{', '.join(grids.values())}): GraspNet decodes one grid")
    keys = sorted({(o.key, o.occurrence) for f in frames for o in f.objects})
    ids = {k: n for n, k in enumerate(keys)}
    objects = {}
    for f in frames:
        for o in f.objects:
            o.obj_id = ids[(o.key, o.occurrence)]
            objects[o.obj_id] = (o.key, o.labels, o.model)
        f.objects.sort(key=lambda o: o.obj_id)
    views, angles, depths = next(iter(grids)) if grids else (0, 0, 0)
    if grids and (views, angles, depths) != GRASPNET_GRID and not config.any_grid:
        raise ExportError(
            f"the grasp labels' grid is {views} views x {angles} angles x {depths} depths (e.g. "
            f"{next(iter(grids.values()))}); graspnetAPI decodes only {GRASPNET_GRID[0]} x "
            f"{GRASPNET_GRID[1]} x {GRASPNET_GRID[2]}: relabel with the recipe's "
            f"grasp_objects.views = {GRASPNET_GRID[0]}, grasp_objects.angles = "
            f"{GRASPNET_GRID[1]} and {GRASPNET_GRID[2]} depths (grasp_objects.depths, the "
            "default), or export with --any-grid for kgdata's own readers")
    return frames, objects, {"views": views, "angles": angles, "depths": depths}


def camera_to_table(plane: dict | None) -> np.ndarray:
    """(4, 4) transform from the camera frame to a table frame (z = the plane's upward normal,
    origin at the plane point nearest the camera, x along the camera's x in the plane);
    identity without a plane. ``plane``: ``normal`` (3,), ``offset`` (normal . X + offset = 0)."""
    if not plane or "normal" not in plane:
        return np.eye(4)
    z = np.asarray(plane["normal"], float)
    z /= np.linalg.norm(z)
    origin = -float(plane["offset"]) * z
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])  # table axes in the camera frame
    out = np.eye(4)
    out[:3, :3] = rotation.T
    out[:3, 3] = -rotation.T @ origin
    return out


def annotation_xml(objects: list[SceneObject]) -> str:
    """graspnetAPI's annotation file of one frame (its ``xmlReader`` reads it)."""
    top = ET.Element("scene")
    for o in objects:
        entry = ET.SubElement(top, "obj")
        ET.SubElement(entry, "obj_id").text = str(o.obj_id)
        ET.SubElement(entry, "obj_name").text = f"{o.obj_id:03d}.ply"
        ET.SubElement(entry, "obj_path").text = f"models/{o.obj_id:03d}/nontextured.ply"
        ET.SubElement(entry, "pos_in_world").text = " ".join(f"{v:.8f}" for v in o.pose[:3, 3])
        x, y, z, w = Rotation.from_matrix(o.pose[:3, :3]).as_quat()
        ET.SubElement(entry, "ori_in_world").text = " ".join(f"{v:.8f}" for v in (w, x, y, z))
    ET.indent(top)
    return ET.tostring(top, encoding="unicode") + "\n"


def _write_mat(path: Path, arrays: dict) -> None:
    import io

    buffer = io.BytesIO()
    scipy.io.savemat(buffer, arrays, do_compression=True)
    write_bytes(path, buffer.getvalue())


@dataclass(frozen=True)
class SceneWrite:
    """One kgdata frame written as GraspNet scene ``number`` (a work unit).

    Attributes
    ----------
    plan
        The frame and its objects.
    number
        The GraspNet scene number.
    scenes_dir
        The run's scenes folder.
    tmp
        The export's temporary root.
    config
        The export options.
    label_dtype
        The segmentation's integer type (uint8 below 255 objects, else uint16).
    """

    plan: FramePlan
    number: int
    scenes_dir: Path
    tmp: Path
    config: GraspNetExportConfig
    label_dtype: type


def write_scene(unit: SceneWrite) -> UnitResult:
    """Write one GraspNet scene; ``info["files"]`` counts the files linked and copied."""
    plan, number, scenes_dir, tmp = unit.plan, unit.number, unit.scenes_dir, unit.tmp
    config, label_dtype, files = unit.config, unit.label_dtype, {"link": 0, "copy": 0}
    scene_name = f"scene_{number:04d}"
    root = tmp / "scenes" / scene_name
    cam = root / config.camera
    scene_dir = scenes_dir / plan.scene
    camera = nocs.read_scene_camera(scene_dir)
    k = np.array(camera.get("K") or [[camera["fx"], 0, camera["cx"]],
                                     [0, camera["fy"], camera["cy"]], [0, 0, 1]], float)
    write_text(root / "object_id_list.txt", "".join(f"{o.obj_id}\n" for o in plan.objects))
    write_npy(root / "rs_wrt_kn.npy", np.eye(4))
    write_npy(cam / "camK.npy", k)
    write_npy(cam / "camera_poses.npy", np.repeat(np.eye(4)[None], config.annotations, 0))
    write_npy(cam / "cam0_wrt_table.npy", camera_to_table(camera.get("plane")))
    name = f"{ANNOTATION:04d}"
    files[place_file(nocs.frame_path(scene_dir, plan.frame, "color"),
                     cam / "rgb" / f"{name}.png", config.link)] += 1
    files[place_file(nocs.frame_path(scene_dir, plan.frame, "composed"),
                     cam / "depth" / f"{name}.png", config.link)] += 1
    mask = nocs.read_mask(nocs.frame_path(scene_dir, plan.frame, "mask"))
    seg = np.zeros(mask.shape, label_dtype)
    for o in plan.objects:
        seg[mask == o.inst_id] = o.obj_id + 1
    write_bytes(cam / "label" / f"{name}.png", nocs.encode_png(seg))
    poses = np.stack([o.pose[:3, :4] for o in plan.objects], axis=-1) if plan.objects \
        else np.zeros((3, 4, 0))
    _write_mat(cam / "meta" / f"{name}.mat", {
        "poses": poses, "intrinsic_matrix": k, "factor_depth": np.array([[1000.0]]),
        "cls_indexes": np.array([[o.obj_id + 1 for o in plan.objects]], np.float64)})
    write_text(cam / "annotations" / f"{name}.xml", annotation_xml(plan.objects))
    collision = read_graspness(plan.collision)
    order = [int(i) for i in collision.get("inst_ids", [])]
    arrays = []
    for index, o in enumerate(plan.objects):
        if o.inst_id not in order:
            raise InputError(plan.collision, f"no collision label of instance {o.inst_id}")
        block = collision[f"arr_{order.index(o.inst_id)}"].astype(bool)
        with np.load(tmp / "grasp_label" / f"{o.obj_id:03d}_labels.npz") as label:
            block |= label["collision"]  # graspnetAPI reads the scene's collisions only
        arrays.append(Streamed(f"arr_{index}", np.bool_, block.shape, iter([block])))
    write_npz(tmp / "collision_label" / scene_name / "collision_labels.npz", arrays)
    graspness = read_graspness(plan.graspness)
    depth = nocs.read_depth(nocs.frame_path(scene_dir, plan.frame, "composed"))
    values = graspness.get("graspness_normalized_map", graspness.get("graspness_map"))
    if values is None or values.shape != depth.shape:
        raise InputError(plan.graspness, "no graspness_map of the frame's size")
    per_point = np.nan_to_num(values[depth > 0], nan=0.0).astype(np.float32)[:, None]
    write_npy(tmp / "graspness" / scene_name / config.camera / f"{name}.npy", per_point)
    copies = [cam / f"{kind}/{name}.{ext}" for kind, ext in (
        ("rgb", "png"), ("depth", "png"), ("label", "png"), ("meta", "mat"),
        ("annotations", "xml"))] + [tmp / "graspness" / scene_name / config.camera /
                                    f"{name}.npy"]
    for annotation in range(1, config.annotations):  # the same frame again: links
        for path in copies:
            place_file(path, path.with_name(f"{annotation:04d}{path.suffix}"), "hardlink")
    return UnitResult(f"scene_{number:04d}", "done", info={"files": files})


#: The grid graspnetAPI's ``loadGrasp`` and evaluation hard-code: (views, angles, depths).
GRASPNET_GRID = (300, 12, 4)
#: Every point of a model's surface lies within this distance (m) of a ``nontextured.ply``
#: vertex (GraspNet's models are dense point clouds; its evaluation's object points).
MODEL_POINT_COVER = 0.0015
#: ``textured.sdf``: nodes across the mesh's longest side (dex-net's default SDF dimension),
#: no finer than ``SDF_MIN_SPACING`` (m), and nodes of padding around the mesh's box.
SDF_CELLS = 100
SDF_MIN_SPACING = 0.001
SDF_PADDING = 5
#: graspnetAPI's evaluation gripper: finger height, palm depth (m), the voxel (m) its
#: object points are thinned to, and the fewest of them between the fingers of a grasp.
EVAL_HEIGHT = 0.02
EVAL_PALM_DEPTH = 0.02
EVAL_VOXEL = 0.008
EVAL_EMPTY_POINTS = 10
#: Candidates tested at once by :func:`evaluator_empty`.
EVAL_CHUNK = 2048
#: Grasp points per block :func:`evaluator_label` reads of a label file (a full grid's
#: point holds 14,400 candidates: ~0.2 MB of offsets).
LABEL_BLOCK_POINTS = 256


def dense_model_points(vertices: np.ndarray, faces: np.ndarray, cover: float) -> np.ndarray:
    """(V + P, 3) the mesh's vertices, in order, then points on its triangles such that every
    surface point is within ``cover`` of one of the rows (same unit as ``vertices``)."""
    vertices = np.asarray(vertices, np.float64)
    lattice = np.unique(surface_lattice(vertices, faces, cover), axis=0)
    return np.concatenate([vertices, lattice[_rows_not_in(lattice, vertices)]])


def _rows_not_in(rows: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(R,) bool: which of ``rows`` (R, 3) are no row of ``others`` (O, 3) (exact match)."""
    both = np.concatenate([others, rows])
    _, first = np.unique(both, axis=0, return_index=True)
    keep = np.zeros(len(both), bool)
    keep[first] = True
    return keep[len(others):]


def signed_distance_grid(mesh: trimesh.Trimesh, spacing: float,
                         padding: int) -> tuple[np.ndarray, np.ndarray]:
    """The signed distance (negative inside) of a watertight mesh on a regular grid: nodes
    every ``spacing`` over its bounding box grown by ``padding`` nodes on each side.

    Returns ``values`` (nx, ny, nz) indexed [i, j, k] = node ``origin + spacing * (i, j, k)``
    and ``origin`` (3,), in the mesh's unit.
    """
    import open3d as o3d

    low, high = mesh.bounds
    origin = low - padding * spacing
    shape = np.ceil((high - low) / spacing).astype(int) + 2 * padding + 1
    axes = [origin[d] + spacing * np.arange(shape[d]) for d in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    values = scene.compute_signed_distance(o3d.core.Tensor(nodes.astype(np.float32))).numpy()
    return values.astype(np.float64).reshape(shape), origin


def evaluator_points(points: np.ndarray) -> np.ndarray:
    """graspnetAPI's object points for its collision and empty checks: (P, 3) open3d's voxel
    down-sampling (one mean point per ``EVAL_VOXEL`` voxel) of the model's (N, 3) points."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(cloud.voxel_down_sample(EVAL_VOXEL).points)


def valid_candidates(label: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The label's valid candidates (``scores > 0``, no ``collision``) as graspnetAPI decodes
    them, in the object frame: ``valid`` (Np, V, A, D) bool, and for its K true cells the
    grasp points (K, 3), rotations (K, 3, 3) (columns approach, closing, height) and offsets
    (K, 3) [angle, depth, width].

    ``label``: ``points`` (Np, 3), ``offsets`` (Np, V, A, D, 3), ``collision``, ``scores``
    (Np, V, A, D), ``views`` (V, 3), ``angles`` (A,).
    """
    valid = (label["scores"] > 0) & ~label["collision"]
    point, view, angle, _ = np.nonzero(valid)
    rotations = grasp_rotations(label["views"], label["angles"])[view, angle]
    return (valid, label["points"][point].astype(np.float64), rotations,
            label["offsets"][valid].astype(np.float64))


def evaluator_empty(centres: np.ndarray, rotations: np.ndarray, offsets: np.ndarray,
                    points: np.ndarray) -> np.ndarray:
    """(K,) bool: grasps with fewer than ``EVAL_EMPTY_POINTS`` of ``points`` (P, 3), the
    evaluation's object points (:func:`evaluator_points`), between the fingers: the box x in
    (-palm depth, depth), |y| <= width / 2, |z| < height / 2 of the grasp frame, as
    graspnetAPI's evaluation counts them. Grasps as :func:`valid_candidates` gives them."""
    empty = np.zeros(len(centres), bool)
    for start in range(0, len(centres), EVAL_CHUNK):
        part = slice(start, start + EVAL_CHUNK)
        local = np.einsum("knd,kde->kne", points[None] - centres[part, None], rotations[part])
        depth, half = offsets[part, 1, None], offsets[part, 2, None] / 2
        inside = ((np.abs(local[..., 2]) < EVAL_HEIGHT / 2) & (local[..., 0] > -EVAL_PALM_DEPTH)
                  & (local[..., 0] < depth) & (np.abs(local[..., 1]) <= half))
        empty[part] = inside.sum(axis=1) < EVAL_EMPTY_POINTS
    return empty


def jaws_meet_short(mesh: trimesh.Trimesh, centres: np.ndarray, rotations: np.ndarray,
                    offsets: np.ndarray, margin: float) -> np.ndarray:
    """(K,) bool: grasps where a jaw, closing from width / 2 towards the centre of its line
    (grasp point + depth * approach), meets the mesh less than ``margin`` before that centre
    or not at all. dex-net, which the evaluation re-closes each grasp with, finds a contact
    only where its signed distance grid sees the surface before the end of the jaw's path, so
    ``margin`` is that grid's spacing (m). Grasps as :func:`valid_candidates` gives them."""
    middle = centres + offsets[:, 1, None] * rotations[:, :, 0]
    closing, half = rotations[:, :, 1], offsets[:, 2] / 2
    short = np.zeros(len(centres), bool)
    for side in (1.0, -1.0):
        start = middle + side * half[:, None] * closing
        hits, rays, _ = mesh.ray.intersects_location(start, -side * closing,
                                                     multiple_hits=False)
        travel = np.full(len(centres), np.inf)
        travel[rays] = np.linalg.norm(hits - start[rays], axis=1)
        short |= travel > half - margin
    return short


def evaluator_label(labels: Path, mesh: trimesh.Trimesh, model_points: np.ndarray,
                    sdf_spacing: float) -> list[Streamed] | None:
    """The members of an object's ``grasp_label`` file: kgdata's label with the valid
    candidates graspnetAPI's evaluation would reject marked colliding: empty
    (:func:`evaluator_empty` on the ``nontextured.ply`` points ``model_points``) or closing on
    the surface too near the centre for dex-net (:func:`jaws_meet_short`, ``sdf_spacing``);
    None when there are none (the label is exported as it is).

    Read in blocks of ``LABEL_BLOCK_POINTS`` points (a full grid's label is ~0.5 GB): the
    check keeps only the new collision flags (an eighth of ``scores``); the members handed
    back read the file again as they are written."""
    with np.load(labels) as source:
        order = list(source.files)
        small = {name: source[name] for name in order if name not in ("points", *LABEL_ARRAYS)}
    evaluation = evaluator_points(model_points)
    collision, shapes, any_rejected = [], {}, False
    for block in iter_label_blocks(labels, LABEL_BLOCK_POINTS):
        label = {"points": block.points, "offsets": block.offsets, "collision": block.collision,
                 "scores": block.scores, "views": small["views"], "angles": small["angles"]}
        valid, centres, rotations, offsets = valid_candidates(label)
        rejected = (evaluator_empty(centres, rotations, offsets, evaluation)
                    | jaws_meet_short(mesh, centres, rotations, offsets, sdf_spacing))
        flags = block.collision.copy()
        flags[valid] = rejected
        collision.append(flags)
        any_rejected |= bool(rejected.any())
        for name in ("points", *LABEL_ARRAYS):
            array = getattr(block, name)
            count = shapes[name][0][0] if name in shapes else 0
            shapes[name] = (count + len(array), *array.shape[1:]), array.dtype
    if not any_rejected:
        return None
    members = []
    for name in order:
        if name == "collision":
            members.append(Streamed(name, np.dtype(bool), shapes[name][0], iter(collision)))
        elif name in shapes:
            members.append(Streamed(name, shapes[name][1], shapes[name][0],
                                    iter_member_blocks(labels, name, LABEL_BLOCK_POINTS)))
        else:
            members.append(Streamed(name, small[name].dtype, small[name].shape,
                                    iter([small[name]])))
    return members


def write_objects(objects: dict, tmp: Path, link: str, files: dict[str, int]) -> None:
    """Each object's metric model (``nontextured.ply``, ``textured.obj``, ``textured.sdf``)
    and grasp label (:func:`evaluator_label`) under ``tmp``; ``files`` counts the labels
    linked (``link``) or copied as they are, and rewritten ones as copies.

    A model shown twice in a frame is two objects of the same files: they are computed for its
    first object and hard-linked for the others (the SDF and the label check are the cost)."""
    first: dict[Path, int] = {}  # label file -> the object id its files were written for
    for obj_id, (_key, labels, model_dir) in sorted(objects.items()):
        folder = tmp / "models" / f"{obj_id:03d}"
        target = tmp / "grasp_label" / f"{obj_id:03d}_labels.npz"
        if labels in first:
            done = first[labels]
            for name in ("nontextured.ply", "textured.obj", "textured.sdf"):
                place_file(tmp / "models" / f"{done:03d}" / name, folder / name, "hardlink")
            files[place_file(tmp / "grasp_label" / f"{done:03d}_labels.npz", target,
                             link)] += 1
            continue
        first[labels] = obj_id
        model = read_model(model_dir)
        nocs_mesh = model.mesh()
        mesh = trimesh.Trimesh(np.asarray(nocs_mesh.vertices) * model.metric_diagonal,
                               nocs_mesh.faces, process=False)
        points = dense_model_points(mesh.vertices, mesh.faces, MODEL_POINT_COVER)
        write_bytes(folder / "nontextured.ply", trimesh.Trimesh(points, mesh.faces, process=False)
                    .export(file_type="ply"))
        write_text(folder / "textured.obj", trimesh.exchange.obj.export_obj(
            mesh, include_normals=False, include_color=False, include_texture=False,
            header=None))
        spacing = max(float(mesh.extents.max()) / SDF_CELLS, SDF_MIN_SPACING)
        values, origin = signed_distance_grid(mesh, spacing, SDF_PADDING)
        write_sdf(folder / "textured.sdf", values, origin, spacing)
        members = evaluator_label(labels, mesh, points, spacing)
        if members is None:
            files[place_file(labels, target, link)] += 1
        else:
            write_npz(target, members)
            files["copy"] += 1


__all__ = ["plan_export", "ExportError"]

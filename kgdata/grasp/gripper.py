"""Gripper models: the geometry every grasp stage computes with, from the validated configs of
:mod:`kgdata.config.gripper`.

Three kinds, all TOML-configurable (``kind = "graspnet"``, ``"box"`` or ``"mesh"``; unknown
keys fail):

- :class:`GraspNetGripper`, GraspNet-1Billion's *evaluation* gripper (graspnetAPI's
  ``collision_detection``, the model its AP is computed with; preset ``graspnet``): in the
  grasp frame, fingers x in (-depth_base, d), |y| in (w/2, w/2 + finger_width), |z| < height/2;
  the palm x in (-depth_base - finger_width, -depth_base), |y| < w/2 + finger_width. The fingers
  grow with the depth d while the palm stays put. A grasp holding fewer than ``empty_points``
  object points (voxel ``empty_voxel``) between the fingers is empty. Use it for labels that
  mean what GraspNet's evaluation means.
- :class:`BoxGripper`, the parallel-jaw box model of graspnet-baseline's post-processing
  ``ModelFreeCollisionDetector`` (preset ``graspnet-detector``): fixed-length fingers whose tips
  sit at the depth, a palm and an approach corridor behind them, all shifted with the depth.
  Use it to reproduce that detector's filtering of predictions.
- :class:`MeshGripper`, a hand mesh and one finger mesh (the second finger is the first turned
  by pi about the approach axis), e.g. the Franka hand; collisions are tested against the
  meshes themselves (FCL), which must be watertight.

All compile to a :class:`GripperGeometry` in the GraspNet grasp frame: x = approach, y =
closing direction, z = finger height, the origin at the grasp point. A vertex is placed at
``p0 + alpha * (w / 2) * y + beta * d * x`` for opening w and depth d: alpha is +1 on the +y
finger, -1 on the -y finger and 0 on fixed parts; beta is 1 on parts that move with the depth
(the fingertips pass d beyond the grasp point) and 0 on parts that stay (GraspNet's palm).
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from kgdata.config.gripper import (
    GRIPPERS,
    MOUNT_REACH,
    PRESETS,
    BoxGripper,
    GraspNetGripper,
    GripperConfig,
    MeshGripper,
    gripper_from_dict,
)
from kgdata.errors import ConfigError
from kgdata.geometry import axis_vector


def load_gripper(spec: str | Path) -> GripperConfig:
    """A preset name (``graspnet``) or a gripper TOML file."""
    path = Path(spec)
    if str(spec) in PRESETS:
        return PRESETS[str(spec)]
    if not path.is_file():
        raise ConfigError(f"gripper {str(spec)!r}: neither a preset ({', '.join(PRESETS)}) nor "
                          "a TOML file")
    try:
        table = tomllib.loads(path.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the gripper ({exc})") from None
    table.setdefault("name", path.stem)
    gripper = gripper_from_dict(table, base=path.parent, where=str(path))
    try:  # meshes loadable, watertight, fingers facing: before any work
        gripper_geometry(gripper)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return gripper


@dataclass(frozen=True)
class Box:
    """An axis-aligned box of the grasp frame whose extents may follow the opening and depth.

    At opening w and depth d the box spans x in ``[x[0] + beta[0] * d, x[1] + beta[1] * d]``,
    y in ``[alpha[0] * w/2 + y[0], alpha[1] * w/2 + y[1]]`` and z in ``z`` (metres, grasp
    frame with the origin at the grasp point).
    """

    name: str
    x: tuple[float, float]
    y: tuple[float, float]
    alpha: tuple[float, float]
    z: tuple[float, float]
    beta: tuple[float, float] = (1.0, 1.0)

    def corners(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The 8 corners at zero opening and depth (8, 3), their alpha (8,) and beta (8,)."""
        index = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        corners = np.stack([np.asarray(self.x)[index[:, 0]], np.asarray(self.y)[index[:, 1]],
                            np.asarray(self.z)[index[:, 2]]], axis=1).astype(float)
        return (corners, np.asarray(self.alpha, float)[index[:, 1]],
                np.asarray(self.beta, float)[index[:, 0]])

    def grown(self, margin: float) -> Box:
        """The box grown by ``margin`` (m) on every side."""
        return Box(self.name, (self.x[0] - margin, self.x[1] + margin),
                   (self.y[0] - margin, self.y[1] + margin), self.alpha,
                   (self.z[0] - margin, self.z[1] + margin), self.beta)

    def bounds(self, width: float, depth: float) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) of the box at opening ``width`` and depth ``depth``."""
        corners, alpha, beta = self.corners()
        placed = corners + np.outer(alpha * width / 2.0, [0, 1, 0]) + np.outer(beta * depth,
                                                                                [1, 0, 0])
        return placed.min(axis=0), placed.max(axis=0)


@dataclass(frozen=True)
class GripperGeometry:
    """What the stages compute with (see the module docstring for the frame).

    Attributes
    ----------
    name, max_width, closing_offset
        From the config.
    collision
        ``"boxes"``: ``solids`` are the gripper's exact solid volume (box grippers); ``"mesh"``:
        collisions are tested against the surface (FCL), ``solids`` only outline the parts.
    solids
        Boxes that must not contain object points (fingers, palm, approach corridor).
    inner
        The space between the fingers, which must hold at least ``empty_points`` object points
        sampled one per ``empty_voxel``.
    vertices, alpha, beta, faces
        The surface at zero opening and depth: (V, 3) float64, (V,), (V,), (F, 3) int64.
    hull_vertices, hull_alpha, hull_beta
        Convex-hull vertices of each rigid part, for exact half-space (table) tests.
    """

    name: str
    max_width: float
    closing_offset: float
    collision: str
    solids: tuple[Box, ...]
    inner: Box
    empty_points: int
    empty_voxel: float
    vertices: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    faces: np.ndarray
    hull_vertices: np.ndarray
    hull_alpha: np.ndarray
    hull_beta: np.ndarray

    def place(self, vertices: np.ndarray, alpha: np.ndarray, beta: np.ndarray, width: float,
              depth: float) -> np.ndarray:
        """Vertices (V, 3) at zero opening and depth moved to opening ``width``, ``depth``."""
        return vertices + np.outer(alpha * width / 2.0, [0.0, 1.0, 0.0]) \
            + np.outer(beta * depth, [1.0, 0.0, 0.0])

    def surface(self, width: float, depth: float = 0.0) -> trimesh.Trimesh:
        """The gripper surface at opening ``width`` and depth ``depth`` (grasp frame)."""
        return trimesh.Trimesh(self.place(self.vertices, self.alpha, self.beta, width, depth),
                               self.faces, process=False)

    def bounding_sphere(self, max_depth: float) -> tuple[np.ndarray, float]:
        """Centre (3,) and radius of a sphere holding the gripper at every opening and every
        depth in [0, max_depth] (vertices are affine in both, so the extremes suffice)."""
        return bounding_sphere(np.vstack([
            self.place(self.hull_vertices, self.hull_alpha, self.hull_beta, w, d)
            for w in (0.0, self.max_width) for d in (0.0, max_depth)]))


def bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """A sphere holding (N, 3) points: their bbox centre (3,) and the farthest point's distance."""
    centre = (points.min(axis=0) + points.max(axis=0)) / 2.0
    return centre, float(np.linalg.norm(points - centre, axis=1).max())


Part = tuple[trimesh.Trimesh, np.ndarray, np.ndarray]  # mesh at zero opening/depth, alpha, beta


def _parts_geometry(gripper, collision: str, parts: list[Part], solids: tuple[Box, ...],
                    inner: Box) -> GripperGeometry:
    """Assemble parts into a geometry."""
    vertices, alpha, beta, faces, hull_v, hull_a, hull_b = [], [], [], [], [], [], []
    offset = 0
    for mesh, part_alpha, part_beta in parts:
        part_vertices = np.asarray(mesh.vertices, float)
        vertices.append(part_vertices)
        alpha.append(part_alpha)
        beta.append(part_beta)
        faces.append(np.asarray(mesh.faces) + offset)
        offset += len(part_vertices)
        hull = np.unique(np.asarray(mesh.convex_hull.faces).ravel()) if len(mesh.faces) > 12 \
            else np.arange(len(part_vertices))
        hull_v.append(part_vertices[hull])
        hull_a.append(part_alpha[hull])
        hull_b.append(part_beta[hull])
    room = inner_capacity(inner, gripper.max_width, gripper.empty_voxel)
    if gripper.empty_points > room:
        raise ConfigError(f"empty_points: {gripper.empty_points} exceeds the {room} voxels of "
                          f"{gripper.empty_voxel} m that fit between the fingers at full opening "
                          "(every grasp would be empty)")
    return GripperGeometry(gripper.name, gripper.max_width, gripper.closing_offset, collision,
                           solids, inner,
                           gripper.empty_points, gripper.empty_voxel, np.vstack(vertices),
                           np.concatenate(alpha), np.concatenate(beta),
                           np.vstack(faces).astype(np.int64), np.vstack(hull_v),
                           np.concatenate(hull_a), np.concatenate(hull_b))


def inner_capacity(inner: Box, width: float, voxel: float) -> int:
    """The most voxel centres (one object point each, spacing ``voxel`` m) the space between
    the fingers can hold at opening ``width`` and depth 0."""
    lo, hi = inner.bounds(width, 0.0)
    return int(np.prod(np.floor(np.maximum(hi - lo, 0.0) / voxel) + 1))


def box_distance(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
    """Distance (m) between two axis-aligned boxes given as (lo (3,), hi (3,)); 0 if they
    touch or overlap."""
    gaps = np.maximum(0.0, np.maximum(b[0] - a[1], a[0] - b[1]))
    return float(np.linalg.norm(gaps))


def _box_parts(boxes: list[Box]) -> list[Part]:
    parts = []
    for box in boxes:
        corners, corner_alpha, corner_beta = box.corners()
        hull = trimesh.convex.convex_hull(corners)
        # the hull keeps the corners but may reorder them: carry each corner's factors along
        order = np.argmin(np.linalg.norm(corners[None] - hull.vertices[:, None], axis=2), axis=1)
        parts.append((hull, corner_alpha[order], corner_beta[order]))
    return parts


def _box_geometry(g: BoxGripper) -> GripperGeometry:
    h, fw, length = g.height / 2.0, g.finger_width, g.finger_length
    z = (-h, h)
    back = -length - g.palm_depth
    solids = [Box("right finger", (-length, 0.0), (0.0, fw), (1.0, 1.0), z),
              Box("left finger", (-length, 0.0), (-fw, 0.0), (-1.0, -1.0), z)]
    if g.palm_depth > 0:
        solids.append(Box("palm", (back, -length), (-fw, fw), (-1.0, 1.0), z))
    if g.approach_corridor > 0:
        solids.append(Box("approach corridor", (back - g.approach_corridor, back), (-fw, fw),
                          (-1.0, 1.0), z))
    inner = Box("between the fingers", (-length, 0.0), (0.0, 0.0), (-1.0, 1.0), z)
    return _parts_geometry(g, "boxes", _box_parts(solids), tuple(solids), inner)


def _graspnet_geometry(g: GraspNetGripper) -> GripperGeometry:
    h, fw, base = g.height / 2.0, g.finger_width, g.depth_base
    z = (-h, h)
    # fingers from the palm (fixed) to the tips (at the depth): beta 0 at x lo, 1 at x hi
    solids = [Box("right finger", (-base, 0.0), (0.0, fw), (1.0, 1.0), z, (0.0, 1.0)),
              Box("left finger", (-base, 0.0), (-fw, 0.0), (-1.0, -1.0), z, (0.0, 1.0)),
              Box("palm", (-base - fw, -base), (-fw, fw), (-1.0, 1.0), z, (0.0, 0.0))]
    inner = Box("between the fingers", (-base, 0.0), (0.0, 0.0), (-1.0, 1.0), z, (0.0, 1.0))
    return _parts_geometry(g, "boxes", _box_parts(solids), tuple(solids), inner)


def _load_mesh(path: Path, scale: float, key: str) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:
        raise ConfigError(f"{path}: {key}: cannot load the gripper mesh ({exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or not len(mesh.faces):
        raise ConfigError(f"{path}: {key}: the gripper mesh has no triangles")
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices) * scale, mesh.faces)
    if not mesh.is_watertight:
        raise ConfigError(f"{path}: {key}: the gripper mesh is not watertight (collisions "
                          "with it would have holes); close it or give its convex parts")
    return mesh


def _bbox_box(name: str, mesh: trimesh.Trimesh, alpha: float) -> Box:
    lo, hi = mesh.bounds.tolist()
    return Box(name, (lo[0], hi[0]), (lo[1], hi[1]), (alpha, alpha), (lo[2], hi[2]))


def _mesh_geometry(g: MeshGripper) -> GripperGeometry:
    approach, closing = axis_vector(g.approach), axis_vector(g.closing)
    to_grasp = np.eye(4)
    to_grasp[:3, :3] = np.stack([approach, closing, np.cross(approach, closing)])
    hand = _load_mesh(g.hand, g.mesh_scale, "hand")
    finger = _load_mesh(g.finger, g.mesh_scale, "finger")
    finger.apply_translation(np.asarray(g.finger_mount) * g.mesh_scale)
    turn = trimesh.transformations.rotation_matrix(np.pi, approach,
                                                   np.asarray(g.finger_mount) * g.mesh_scale)
    other = finger.copy()
    other.apply_transform(turn)
    plus, minus = (finger, other) if g.finger_side == "+" else (other, finger)
    for mesh in (hand, plus, minus):
        mesh.apply_transform(to_grasp)
    tips = max(plus.bounds[1][0], minus.bounds[1][0])
    for mesh in (hand, plus, minus):
        mesh.apply_translation([-tips, 0.0, 0.0])
    if hand.bounds[1][0] >= 0.0:
        raise ConfigError(f"{g.hand}: approach {g.approach!r}: the hand reaches "
                          f"{hand.bounds[1][0]:.4f} m beyond the fingertips; the approach "
                          "points from the hand towards the tips")
    for side, mesh in (("+y", plus), ("-y", minus)):
        away = box_distance(hand.bounds, mesh.bounds)
        if away > MOUNT_REACH:
            raise ConfigError(f"{g.finger}: finger_mount: the {side} finger is {away:.4f} m "
                              f"from the hand (at most {MOUNT_REACH} m: fingers are mounted on "
                              "it)")
    # at zero opening the pads meet at y = 0: a finger across it is a wrong mount or side
    gap = 1e-3 * max(1.0, g.max_width * 100)
    if plus.bounds[0][1] < -gap or minus.bounds[1][1] > gap:
        raise ConfigError(f"{g.finger}: finger_mount/finger_side: at zero opening the fingers "
                          f"cross the closing plane (+y finger from y = {plus.bounds[0][1]:.4f} "
                          f"m, -y finger to y = {minus.bounds[1][1]:.4f} m)")
    if plus.bounds[0][1] - minus.bounds[1][1] > 2 * gap:
        raise ConfigError(f"{g.finger}: finger_mount: at zero opening the pads are "
                          f"{plus.bounds[0][1] - minus.bounds[1][1]:.4f} m apart (they must "
                          "meet at the closing plane, or the jaw cannot close)")
    solids = (_bbox_box("hand", hand, 0.0), _bbox_box("+y finger", plus, 1.0),
              _bbox_box("-y finger", minus, -1.0))
    pad_lo, pad_hi = np.maximum(plus.bounds[0], minus.bounds[0]), np.minimum(plus.bounds[1],
                                                                             minus.bounds[1])
    if pad_lo[0] >= pad_hi[0] or pad_lo[2] >= pad_hi[2]:
        raise ConfigError(f"{g.finger}: the two fingers do not face each other (no common "
                          "pad region along the approach and height axes)")
    inner = Box("between the fingers", (float(pad_lo[0]), float(pad_hi[0])),
                (float(minus.bounds[1][1]), float(plus.bounds[0][1])), (-1.0, 1.0),
                (float(pad_lo[2]), float(pad_hi[2])))
    parts = [(mesh, np.full(len(mesh.vertices), a), np.ones(len(mesh.vertices)))
             for mesh, a in ((hand, 0.0), (plus, 1.0), (minus, -1.0))]
    return _parts_geometry(g, "mesh", parts, solids, inner)


_BUILDERS = {"graspnet": _graspnet_geometry, "box": _box_geometry, "mesh": _mesh_geometry}


@functools.lru_cache(maxsize=16)
def _geometry_cached(kind: str, config_json: str) -> GripperGeometry:
    return _BUILDERS[kind](GRIPPERS.validate_json(config_json))


def gripper_geometry(gripper: GripperConfig) -> GripperGeometry:
    """The compiled geometry of a gripper config (cached per process).

    Raises
    ------
    ConfigError
        A mesh gripper whose meshes cannot be loaded, are not watertight, or whose fingers do
        not face each other; the message names the file and the key.
    """
    return _geometry_cached(gripper.kind, gripper.model_dump_json())


def describe(gripper: GripperConfig) -> dict:
    """A JSON-able summary: the config and the derived boxes (what ``gripper show`` prints)."""
    geometry = gripper_geometry(gripper)
    boxes = [{"name": b.name, "x": b.x, "x_per_depth": b.beta, "y": b.y,
              "y_per_half_width": b.alpha, "z": b.z} for b in (*geometry.solids, geometry.inner)]
    return {"config": gripper.model_dump(mode="json"), "frame":
            "x approach, y closing, z finger height; origin at the grasp point, fingertips at "
            "x = depth", "collision": geometry.collision, "boxes": boxes,
            "empty": {"points": geometry.empty_points, "voxel": geometry.empty_voxel},
            "surface": {"vertices": len(geometry.vertices), "faces": len(geometry.faces)}}

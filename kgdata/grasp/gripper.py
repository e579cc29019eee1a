"""Gripper models: validated configs and the geometry every grasp stage computes with.

Two kinds, both TOML-configurable (``kind = "box"`` or ``kind = "mesh"``; unknown keys fail):

- :class:`BoxGripper`, the parallel-jaw box model of GraspNet's collision detector. Its
  defaults are GraspNet's values (preset ``graspnet``).
- :class:`MeshGripper`, a hand mesh and one finger mesh (the second finger is the first turned
  by pi about the approach axis), e.g. the Franka hand.

Both compile to a :class:`GripperGeometry` in the GraspNet grasp frame: x = approach, y =
closing direction, z = finger height, the fingertips at x = 0 (a candidate of depth d is this
geometry shifted by d along x, so the tips pass d beyond the grasp point). Moving parts are
described by a multiplier ``alpha`` of the half opening: a point of the +y finger is at
``p0 + alpha * (w / 2) * y`` with alpha = +1, the -y finger has -1, a fixed palm 0.
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from kgdata.errors import ConfigError
from kgdata.geometry import axis_vector


class _GripperConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "gripper"


class BoxGripper(_GripperConfig):
    """Parallel-jaw box model (GraspNet's ``ModelFreeCollisionDetector``), metres.

    Attributes
    ----------
    finger_width
        Thickness of a finger along the closing direction.
    finger_length
        Length of a finger along the approach direction.
    height
        Extent of fingers and palm along the finger-height axis z.
    palm_depth
        Thickness of the palm (the bar joining the fingers) along the approach direction.
    approach_corridor
        Free space needed behind the palm along -x (GraspNet's ``approach_dist``).
    max_width
        Largest opening between the fingers.
    """

    kind: Literal["box"] = "box"
    finger_width: float = Field(0.01, gt=0.0, le=0.2)
    finger_length: float = Field(0.06, gt=0.0, le=0.5)
    height: float = Field(0.02, gt=0.0, le=0.5)
    palm_depth: float = Field(0.01, ge=0.0, le=0.5)
    approach_corridor: float = Field(0.03, ge=0.0, le=1.0)
    max_width: float = Field(0.1, gt=0.0, le=1.0)


class MeshGripper(_GripperConfig):
    """A hand mesh and a finger mesh with the finger axis and opening.

    Attributes
    ----------
    hand, finger
        Mesh files (relative paths in a TOML file are relative to that file).
    approach, closing
        Axes of the hand frame (e.g. ``+z``, ``+x``): the approach direction and the direction
        in which the finger on the + side opens.
    finger_mount
        Position (hand frame) of the finger mesh's origin at zero opening.
    finger_side
        Side of the closing axis the finger mesh is on; the other finger is it turned by pi
        about the approach axis through the mount.
    max_width
        Largest opening between the finger pads (the fingers move by +-w/2 each).
    mesh_scale
        Multiplier from mesh units to metres.
    """

    kind: Literal["mesh"] = "mesh"
    hand: Path
    finger: Path
    approach: str = "+z"
    closing: str = "+x"
    finger_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    finger_side: Literal["+", "-"] = "-"
    max_width: float = Field(gt=0.0, le=1.0)
    mesh_scale: float = Field(1.0, gt=0.0)

    @model_validator(mode="after")
    def _check(self) -> MeshGripper:
        try:
            approach, closing = axis_vector(self.approach), axis_vector(self.closing)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
        if abs(approach @ closing) > 1e-9:
            raise ValueError(f"approach {self.approach!r} and closing {self.closing!r} are not "
                             "perpendicular")
        for key in ("hand", "finger"):
            if not Path(getattr(self, key)).is_file():
                raise ValueError(f"{key}: mesh file {getattr(self, key)} not found")
        return self


Gripper = Annotated[BoxGripper | MeshGripper, Field(discriminator="kind")]
_GRIPPER = TypeAdapter(Gripper)

#: Packaged presets: name -> config.
PRESETS: dict[str, BoxGripper] = {"graspnet": BoxGripper(name="graspnet")}


def gripper_from_dict(data: dict, base: Path | None = None,
                      where: str = "gripper") -> BoxGripper | MeshGripper:
    """Validate a gripper table; relative mesh paths are resolved against ``base``.

    Raises
    ------
    ConfigError
        Naming the first bad key, e.g. an unknown field.
    """
    data = dict(data)
    data.setdefault("kind", "box")
    if base is not None and data.get("kind") == "mesh":
        for key in ("hand", "finger"):
            if key in data and not Path(data[key]).is_absolute():
                data[key] = str(Path(base) / data[key])
    try:
        return _GRIPPER.validate_python(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        loc = ".".join(str(p) for p in error["loc"][1:] or error["loc"])
        raise ConfigError(f"{where}: {loc}: {error['msg']}") from None


def load_gripper(spec: str | Path) -> BoxGripper | MeshGripper:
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
    return gripper_from_dict(table, base=path.parent, where=str(path))


@dataclass(frozen=True)
class Box:
    """An axis-aligned box of the grasp frame whose y extent may follow the opening.

    ``x`` and ``z`` are (lo, hi) in metres (x relative to the fingertips); the y extent at
    opening w is ``[alpha[0] * w/2 + y[0], alpha[1] * w/2 + y[1]]``.
    """

    name: str
    x: tuple[float, float]
    y: tuple[float, float]
    alpha: tuple[float, float]
    z: tuple[float, float]

    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        """The 8 corners at zero opening (8, 3) and their alpha (8,)."""
        corners = np.array([[x, y, z] for x in self.x for y in (0, 1) for z in self.z], float)
        side = corners[:, 1].astype(int)
        corners[:, 1] = np.asarray(self.y)[side]
        return corners, np.asarray(self.alpha, float)[side]


@dataclass(frozen=True)
class GripperGeometry:
    """What the stages compute with (see the module docstring for the frame).

    Attributes
    ----------
    name, max_width
        From the config.
    solids
        Boxes that must not contain object points (fingers, palm, approach corridor); exact for
        the box model, bounding boxes of the parts for a mesh gripper.
    inner
        The space between the finger pads, which must hold enough of the object.
    vertices, alpha, faces
        The surface at zero opening: (V, 3) float64, (V,) float64, (F, 3) int64.
    hull_vertices, hull_alpha
        Convex-hull vertices of each rigid part, for exact half-space (table) tests.
    """

    name: str
    max_width: float
    solids: tuple[Box, ...]
    inner: Box
    vertices: np.ndarray
    alpha: np.ndarray
    faces: np.ndarray
    hull_vertices: np.ndarray
    hull_alpha: np.ndarray

    def surface(self, width: float) -> trimesh.Trimesh:
        """The gripper surface at opening ``width`` (fingertips at x = 0)."""
        vertices = self.vertices + np.outer(self.alpha * width / 2.0, [0.0, 1.0, 0.0])
        return trimesh.Trimesh(vertices, self.faces, process=False)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre (3,) and radius of a sphere holding the gripper at every opening."""
        return bounding_sphere(np.vstack([
            self.hull_vertices + np.outer(self.hull_alpha * w / 2, [0, 1, 0])
            for w in (0.0, self.max_width)]))


def bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """A sphere holding (N, 3) points: their bbox centre (3,) and the farthest point's distance."""
    centre = (points.min(axis=0) + points.max(axis=0)) / 2.0
    return centre, float(np.linalg.norm(points - centre, axis=1).max())


def _parts_geometry(name: str, max_width: float, parts: list[tuple[trimesh.Trimesh, np.ndarray]],
                    solids: tuple[Box, ...], inner: Box) -> GripperGeometry:
    """Assemble parts (mesh at zero opening, (V,) alpha per vertex) into a geometry."""
    vertices, alpha, faces, hull_v, hull_a = [], [], [], [], []
    offset = 0
    for mesh, part_alpha in parts:
        part_vertices = np.asarray(mesh.vertices, float)
        vertices.append(part_vertices)
        alpha.append(part_alpha)
        faces.append(np.asarray(mesh.faces) + offset)
        offset += len(part_vertices)
        hull = np.unique(np.asarray(mesh.convex_hull.faces).ravel()) if len(mesh.faces) > 12 \
            else np.arange(len(part_vertices))
        hull_v.append(part_vertices[hull])
        hull_a.append(part_alpha[hull])
    return GripperGeometry(name, max_width, solids, inner, np.vstack(vertices),
                           np.concatenate(alpha), np.vstack(faces).astype(np.int64),
                           np.vstack(hull_v), np.concatenate(hull_a))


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
    parts = []
    for box in solids:
        corners, corner_alpha = box.corners()
        hull = trimesh.convex.convex_hull(corners)
        # the hull keeps the corners but may reorder them: carry each corner's alpha along
        order = np.argmin(np.linalg.norm(corners[None] - hull.vertices[:, None], axis=2), axis=1)
        parts.append((hull, corner_alpha[order]))
    return _parts_geometry(g.name, g.max_width, parts, tuple(solids), inner)


def _load_mesh(path: Path, scale: float) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:
        raise ConfigError(f"{path}: cannot load the gripper mesh ({exc})") from None
    return trimesh.Trimesh(np.asarray(mesh.vertices) * scale, mesh.faces, process=False)


def _bbox_box(name: str, mesh: trimesh.Trimesh, alpha: float) -> Box:
    lo, hi = mesh.bounds.tolist()
    return Box(name, (lo[0], hi[0]), (lo[1], hi[1]), (alpha, alpha), (lo[2], hi[2]))


def _mesh_geometry(g: MeshGripper) -> GripperGeometry:
    approach, closing = axis_vector(g.approach), axis_vector(g.closing)
    to_grasp = np.eye(4)
    to_grasp[:3, :3] = np.stack([approach, closing, np.cross(approach, closing)])
    hand = _load_mesh(g.hand, g.mesh_scale)
    finger = _load_mesh(g.finger, g.mesh_scale)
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
    solids = (_bbox_box("hand", hand, 0.0), _bbox_box("+y finger", plus, 1.0),
              _bbox_box("-y finger", minus, -1.0))
    pad_lo, pad_hi = np.maximum(plus.bounds[0], minus.bounds[0]), np.minimum(plus.bounds[1],
                                                                             minus.bounds[1])
    inner = Box("between the fingers", (float(pad_lo[0]), float(pad_hi[0])),
                (float(minus.bounds[1][1]), float(plus.bounds[0][1])), (-1.0, 1.0),
                (float(pad_lo[2]), float(pad_hi[2])))
    parts = [(mesh, np.full(len(mesh.vertices), a))
             for mesh, a in ((hand, 0.0), (plus, 1.0), (minus, -1.0))]
    return _parts_geometry(g.name, g.max_width, parts, solids, inner)


@functools.lru_cache(maxsize=16)
def _geometry_cached(kind: str, config_json: str) -> GripperGeometry:
    gripper = _GRIPPER.validate_json(config_json)
    return _box_geometry(gripper) if kind == "box" else _mesh_geometry(gripper)


def gripper_geometry(gripper: BoxGripper | MeshGripper) -> GripperGeometry:
    """The compiled geometry of a gripper config (cached per process)."""
    return _geometry_cached(gripper.kind, gripper.model_dump_json())


def describe(gripper: BoxGripper | MeshGripper) -> dict:
    """A JSON-able summary: the config and the derived boxes (what ``gripper show`` prints)."""
    geometry = gripper_geometry(gripper)
    boxes = [{"name": b.name, "x": b.x, "y": b.y, "y_per_half_width": b.alpha, "z": b.z}
             for b in (*geometry.solids, geometry.inner)]
    return {"config": gripper.model_dump(mode="json"), "frame":
            "x approach, y closing, z finger height; fingertips at x = 0", "boxes": boxes,
            "surface": {"vertices": len(geometry.vertices), "faces": len(geometry.faces)}}

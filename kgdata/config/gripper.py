"""Gripper configs, validated: what a gripper TOML (or a preset) may say.

Three kinds (``kind = "graspnet"``, ``"box"`` or ``"mesh"``; unknown keys fail):
:class:`GraspNetGripper`, GraspNet-1Billion's evaluation gripper (preset ``graspnet``);
:class:`BoxGripper`, graspnet-baseline's post-processing collision box (preset
``graspnet-detector``); :class:`MeshGripper`, a hand mesh and one finger mesh (e.g. the Franka
hand). What each means, and the geometry every grasp stage computes from them, is in
:mod:`kgdata.grasp.gripper`; the checks that need that geometry (meshes watertight, fingers
facing each other, the empty-grasp count within the fingers' reach) run when a TOML is loaded
(:func:`kgdata.grasp.gripper.load_gripper`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from kgdata.errors import ConfigError
from kgdata.geometry import axis_vector

#: The narrowest opening a gripper may have (m): a jaw that opens less holds nothing the
#: labels' voxels (millimetres) can resolve.
MIN_OPENING = 0.005
#: How far (m) a finger's box may be from the hand's at zero opening: fingers are mounted on
#: the hand, so a mount that leaves a finger floating beside it is a typo.
MOUNT_REACH = 0.01
#: The signed axis names a mesh gripper's ``approach`` and ``closing`` take.
Axis = Literal["+x", "-x", "+y", "-y", "+z", "-z", "x", "y", "z"]


class _GripperConfig(BaseModel):
    # no inf or NaN anywhere: an infinite scale or a NaN mount would reach the geometry
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: str = "gripper"
    #: A grasp is empty with fewer than ``empty_points`` object points (one per voxel of
    #: ``empty_voxel``, m) between the fingers (GraspNet's evaluation: 10 at 8 mm); at most
    #: the voxels the space between the fingers holds at full opening (checked with the
    #: geometry, :func:`gripper_geometry`).
    empty_points: int = Field(10, ge=0)
    empty_voxel: float = Field(0.008, gt=0.0, le=0.1)
    #: How far behind the fingertips (m) the jaws close: GraspNet closes them on the line
    #: through the fingertips (0); a hand whose grasp centre (TCP) sits between its pads gives
    #: the tips-to-TCP distance (the Franka hand: 0.1122 - 0.1034 = 0.0088).
    closing_offset: float = Field(0.0, ge=0.0, le=0.2)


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
    max_width: float = Field(0.1, ge=MIN_OPENING, le=1.0)


class GraspNetGripper(_GripperConfig):
    """GraspNet-1Billion's evaluation gripper (graspnetAPI ``collision_detection``), metres.

    Attributes
    ----------
    finger_width
        Thickness of a finger along the closing direction, and of the palm along the approach.
    height
        Extent of fingers and palm along the finger-height axis z.
    depth_base
        How far behind the grasp point the fingers start (the palm's front face).
    max_width
        Largest opening between the fingers.
    """

    kind: Literal["graspnet"] = "graspnet"
    finger_width: float = Field(0.01, gt=0.0, le=0.2)
    height: float = Field(0.02, gt=0.0, le=0.5)
    depth_base: float = Field(0.02, ge=0.0, le=0.5)
    max_width: float = Field(0.1, ge=MIN_OPENING, le=1.0)


class MeshGripper(_GripperConfig):
    """A hand mesh and a finger mesh with the finger axis and opening.

    Attributes
    ----------
    hand, finger
        Mesh files (relative paths in a TOML file are relative to that file).
    approach, closing
        Axes of the hand frame (``+x``, ``-x``, ``+y``, ``-y``, ``+z``, ``-z``, or unsigned for
        +): the approach direction, from the hand towards the fingertips (the hand must lie
        behind the tips), and the direction in which the finger on the + side opens.
    finger_mount
        Position (hand frame) of the finger mesh's origin at zero opening: both fingers within
        :data:`MOUNT_REACH` of the hand, their pads meeting at the closing plane.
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
    approach: Axis = "+z"
    closing: Axis = "+x"
    finger_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    finger_side: Literal["+", "-"] = "-"
    max_width: float = Field(ge=MIN_OPENING, le=1.0)
    mesh_scale: float = Field(1.0, gt=0.0, le=1000.0)

    @model_validator(mode="after")
    def _check(self) -> MeshGripper:
        approach, closing = axis_vector(self.approach), axis_vector(self.closing)
        if abs(approach @ closing) > 1e-9:
            raise ValueError(f"approach {self.approach!r} and closing {self.closing!r} are not "
                             "perpendicular")
        for key in ("hand", "finger"):
            if not Path(getattr(self, key)).is_file():
                raise ValueError(f"{key}: mesh file {getattr(self, key)} not found")
        return self


GripperConfig = GraspNetGripper | BoxGripper | MeshGripper
Gripper = Annotated[GripperConfig, Field(discriminator="kind")]
#: Validates any of the three kinds by its ``kind`` (dicts, or JSON with ``validate_json``).
GRIPPERS = TypeAdapter(Gripper)

#: Packaged presets: name -> config.
PRESETS: dict[str, GripperConfig] = {
    "graspnet": GraspNetGripper(name="graspnet"),
    "graspnet-detector": BoxGripper(name="graspnet-detector"),
}


def gripper_from_dict(data: dict, base: Path | None = None,
                      where: str = "gripper") -> GripperConfig:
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
        return GRIPPERS.validate_python(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        loc = ".".join(str(p) for p in error["loc"][1:] or error["loc"])
        raise ConfigError(f"{where}: {loc}: {error['msg']}") from None

"""``kgdata grasp objects`` and ``grasp scenes``' options (the grippers they name:
:mod:`kgdata.config.gripper`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from kgdata.config.validation import StageConfig


# --- grasp stages -------------------------------------------------------------------------
class GraspObjectsConfig(StageConfig):
    """Options of ``kgdata grasp objects`` (GraspNet-style object labels).

    Attributes
    ----------
    gripper
        Preset name (``graspnet``) or gripper TOML file (see :mod:`kgdata.grasp.gripper`).
    views, angles, depths
        The candidate grid: approach views on a Fibonacci sphere, in-plane angles k*pi/angles,
        ascending depths (m) the fingertips pass beyond the grasp point (GraspNet: 300, 12,
        0.01-0.04).
    voxel_size
        Grasp points: metric surface samples thinned to one per voxel of this size (m).
    collision_spacing
        Spacing (m) of the surface points tested against the gripper's boxes.
    collision_clearance
        The solid boxes are grown by this (m): with the 4 mm default spacing and 1 mm, 99.8 %
        of label-good grasps on real meshes hold no object point of a 2 mm sampling in the
        fingers or palm (97.7 % without it).
    width_margin
        Clearance (m) added on each side of the farther contact to make the opening.
    block_points
        Grasp points per work unit (bounds memory; units run in parallel).
    seed
        Seed of the surface sampling.
    """

    gripper: str = "graspnet"
    views: int = Field(300, ge=1, le=100_000)
    angles: int = Field(12, ge=1, le=720)
    depths: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04)
    voxel_size: float = Field(0.005, gt=0.0, le=1.0)
    collision_spacing: float = Field(0.004, gt=0.0005, le=0.1)
    collision_clearance: float = Field(0.001, ge=0.0, le=0.01)
    width_margin: float = Field(0.005, gt=0.0, le=0.1)
    block_points: int = Field(64, ge=1, le=100_000)
    seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _grid(self) -> GraspObjectsConfig:
        depths = list(self.depths)
        if not depths or any(d <= 0 for d in depths) or depths != sorted(set(depths)):
            raise ValueError(f"depths {depths}: give distinct positive depths in ascending order")
        return self

    def fingerprint(self) -> dict:
        """The options that change the labels (what the resume check compares)."""
        return self.model_dump(mode="json", exclude={"block_points", "gripper"})


class GraspScenesConfig(StageConfig):
    """Options of ``kgdata grasp scenes`` (scene collision labels and graspness).

    Attributes
    ----------
    mu_max
        A candidate counts for graspness when 0 < mu <= mu_max and it is collision-free.
    gripper
        Preset name or TOML file; default: the gripper the object labels were made with.
    figure
        Write ``<frame>_graspness.png`` (heat map over the colour image).
    graspable_threshold
        A point is graspable when its per-frame normalised graspness exceeds this (GSNet's
        graspness threshold: 0.1).
    collision
        ``"fast"``: distance-field certificates, then exact triangle tests of what they leave
        open (FCL for mesh grippers); the same flags as ``"exact"``: FCL for every pair (the
        reference).
    collision_scope
        ``"all"``: every candidate; ``"observed"``: only those of label points that some
        observed point takes its graspness from (observed graspness unchanged; the other
        candidates stay flagged in the collision grids and their ``label_graspness`` is NaN).
    chunk_candidates
        Candidates tested at a time (bounds memory).
    cache_models
        Models whose candidate tables and distance fields a worker keeps in memory.
    """

    mu_max: float = Field(0.8, gt=0.0, le=1.0)
    graspable_threshold: float = Field(0.1, ge=0.0, lt=1.0)
    gripper: str | None = None
    figure: bool = True
    collision: Literal["fast", "exact"] = "fast"
    collision_scope: Literal["all", "observed"] = "all"
    chunk_candidates: int = Field(200_000, ge=1, le=100_000_000)
    cache_models: int = Field(16, ge=1, le=10_000)

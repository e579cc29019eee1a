"""``kgdata verify``'s tolerances."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kgdata.config.validation import StageConfig


class VerifyConfig(StageConfig):
    """Tolerances of ``kgdata verify`` (and the ``verify`` stage of a recipe).

    Attributes
    ----------
    min_pixels
        Check the pose of instances with at least this many pixels.
    max_rotation
        Rotation tolerance (deg).
    max_translation
        Translation tolerance (cm).
    max_scale
        Relative scale tolerance.
    min_iou
        Smallest 3D IoU.
    intrinsics
        camera or real: the NOCS intrinsics for scenes without scene_camera.json.
    """

    min_pixels: int = Field(500, ge=0)
    max_rotation: float = Field(2.0, gt=0.0)
    max_translation: float = Field(1.0, gt=0.0)
    max_scale: float = Field(0.02, gt=0.0)
    min_iou: float = Field(0.9, ge=0.0, le=1.0)
    intrinsics: Literal["camera", "real"] | None = None

"""``kgdata export nocs`` and ``export graspnet``'s options."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kgdata.config.validation import StageConfig


# --- exports ---------------------------------------------------------------------------
class NocsExportConfig(StageConfig):
    """Options of ``kgdata export nocs``.

    Attributes
    ----------
    repack
        Re-pack frames into folders of exactly 10; without it every source scene must hold
        exactly 10 frames.
    remainder
        A split whose frame count is not a multiple of 10: ``error`` (default) or ``drop`` the
        last frames (listed in ``export.json``).
    val_fraction, seed
        The scene split (default: the run's shard options, else 0.1 and 0).
    link
        ``hardlink`` frame files where the file system allows (else copy), or ``copy``.
    synsets
        Synset ids of categories outside the six NOCS ones (``{category: synset}``).
    force
        Replace an existing output folder (once the new export is complete).
    """

    repack: bool = True
    remainder: Literal["error", "drop"] = "error"
    val_fraction: float | None = Field(None, ge=0.0, le=1.0)
    seed: int | None = Field(None, ge=0)
    link: Literal["hardlink", "copy"] = "hardlink"
    synsets: dict[str, str] = {}
    force: bool = False


class GraspNetExportConfig(StageConfig):
    """Options of ``kgdata export graspnet``.

    Attributes
    ----------
    camera
        GraspNet camera folder name the frames go to.
    link
        ``hardlink`` colour, depth and label files where the file system allows, or ``copy``.
    unlabelled
        An instance without grasp labels: ``error`` (default), or ``background`` (left out of
        the scene: label 0, no pose).
    annotations
        Annotations per scene: the frame as annotation 0000, linked again as 0001.. (256, the
        default, is what graspnetAPI's ``GraspNet`` and ``GraspNetEval`` read per scene; the
        same frame each time).
    any_grid
        Export labels of a grid other than GraspNet's 300 views x 12 angles x 4 depths (for
        kgdata's own readers: graspnetAPI's ``loadGrasp`` and evaluation cannot decode them);
        refused by default.
    scale_tolerance
        Largest relative difference between an instance's rendered scale and the metric size
        its labels were made at.
    force
        Replace an existing output folder (once the new export is complete).
    """

    camera: Literal["realsense", "kinect"] = "realsense"
    link: Literal["hardlink", "copy"] = "hardlink"
    unlabelled: Literal["error", "background"] = "error"
    scale_tolerance: float = Field(0.005, gt=0.0, le=0.5)
    annotations: int = Field(256, ge=1, le=256)
    any_grid: bool = False
    force: bool = False

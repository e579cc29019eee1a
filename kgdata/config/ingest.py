"""``kgdata ingest nocs``'s options."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kgdata.config.validation import StageConfig

SplitName = Literal["camera/train", "camera/val", "real/train", "real/test"]


class IngestNocsConfig(StageConfig):
    """Options of ``kgdata ingest nocs``.

    Attributes
    ----------
    splits
        The released splits to read (:data:`kgdata.io.nocs_release.SPLITS`).
    min_pixels
        An instance needs this many pixels with depth to be fitted (SPD's 64).
    max_residual
        Largest median distance between the fitted NOCS points and the observed ones, as a
        share of the fitted scale (the bbox diagonal); a worse fit is left out.
    min_inliers
        Smallest share of RANSAC inliers (SPD's 0.1); fewer and the fit is left out.
    model_points
        Surface points sampled per model (``points.npy``).
    seed
        Seed of the RANSAC draws and the model points.
    """

    splits: tuple[SplitName, ...] = ("camera/train", "camera/val", "real/train", "real/test")
    min_pixels: int = Field(64, ge=5)
    max_residual: float = Field(0.05, gt=0.0)
    min_inliers: float = Field(0.1, gt=0.0, le=1.0)
    model_points: int = Field(2048, ge=16)
    seed: int = Field(0, ge=0)

    def fingerprint(self) -> dict:
        """The options that change a frame's files (what the resume check compares)."""
        return self.model_dump(mode="json", exclude={"splits"})

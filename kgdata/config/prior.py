"""``kgdata prior``'s options."""

from __future__ import annotations

from pydantic import Field

from kgdata.config.validation import StageConfig


class PriorConfig(StageConfig):
    """Options of ``kgdata prior`` (see :class:`kgdata.prior.kgm.KnowledgeGuidedModel`).

    Attributes
    ----------
    points
        Np, points of the categorical model and rows of the DPM.
    oversample
        k: each instance contributes ``points * k`` surface points to the model.
    dimensionless
        Align per-axis unit-box shapes (KGNet's dimensionless normalisation).
    gpa_iterations, icp_iterations, kmeans_iterations
        Rounds of align -> mean of correspondences; ICP refits; Lloyd iterations.
    trim
        Share of pooled points farthest from the mean shape left out of the clustering.
    categories
        Build only these categories (default: every category folder).
    reference
        A ``mean_points_emb.npy`` (SPD order) to compare against in reports and figures.
    seed
        Seed of the stage (medoid candidates of large categories, emptied clusters).
    """

    points: int = Field(1024, ge=16, le=100_000)
    oversample: int = Field(2, ge=1, le=16)
    dimensionless: bool = True
    gpa_iterations: int = Field(3, ge=1, le=20)
    icp_iterations: int = Field(30, ge=0, le=500)
    kmeans_iterations: int = Field(30, ge=1, le=1000)
    trim: float = Field(0.05, ge=0.0, lt=0.5)
    categories: tuple[str, ...] | None = None
    reference: str | None = None
    seed: int = Field(0, ge=0)

    def estimator_params(self) -> dict:
        """Keyword arguments of :class:`~kgdata.prior.kgm.KnowledgeGuidedModel`."""
        return self.model_dump(include={"points", "oversample", "dimensionless",
                                        "gpa_iterations", "icp_iterations",
                                        "kmeans_iterations", "trim"})

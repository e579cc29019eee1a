"""Knowledge-guided categorical model (KGM) of one category, and its mean-shape baseline.

Method (the KGNet paper's, as this module implements it):

1. per instance, ``points * oversample`` NOCS surface points (farthest point sampling), made
   dimensionless (bbox centred, each axis scaled to extent 1) unless turned off;
2. reference = the medoid instance (lowest mean Chamfer distance to the others); every instance
   is aligned to it by ICP with scale (rotation only about y for symmetric categories);
3. dense correspondence of the reference on each aligned instance (closest points both ways);
   the reference becomes the mean of the correspondences and the alignment is repeated
   (generalised Procrustes). The final mean of correspondences is the mean-shape baseline;
4. the instances are pooled in their own NOCS shapes (the working frame only served the
   correspondences: per-axis scaling, scale and shift are undone, the refined rotation is kept),
   the share ``trim`` farthest from the mean shape is left out, and the rest is clustered into
   ``points`` centres (Lloyd's k-means started from the mean shape); the centres, projected onto
   the local surface of the pooled points and NOCS-normalised (bbox centred, diagonal 1), are
   the categorical model.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from kgdata.geometry import (
    bbox_center_extents,
    chamfer_distance,
    nocs_normalize_points,
    rotation_about_y,
)
from kgdata.mesh.sample import farthest_point_indices
from kgdata.prior.correspondence import bidirectional_targets
from kgdata.prior.registration import Similarity, icp_similarity

#: Points per instance used to pick the medoid and the starting yaw (cheap Chamfer).
PROBE_POINTS = 256
#: Points per instance that ICP aligns (the correspondences use all of them).
ICP_POINTS = 512
#: At most this many medoid candidates (drawn from the seed); keeps the cost linear in n.
MEDOID_CANDIDATES = 64
#: A yaw other than the given orientation starts the alignment only when it is this much closer.
YAW_MARGIN = 0.8


def even_subset(points: np.ndarray, count: int) -> np.ndarray:
    """``count`` evenly spread points of (N, 3) ``points`` (farthest point sampling), float64."""
    return np.asarray(points, np.float64)[farthest_point_indices(points, count)]


def to_unit_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dimensionless shape: bbox centred at 0, every axis scaled to extent 1.

    Returns
    -------
    unit
        (N, 3) float64 points in [-0.5, 0.5]^3.
    extents
        (3,) bbox extents of the input (the scaling to undo).
    """
    center, extents = bbox_center_extents(points)
    return (points - center) / np.maximum(extents, 1e-9), extents


def frame_normalize(points: np.ndarray, dimensionless: bool) -> np.ndarray:
    """Bring (N, 3) points to the working frame: unit box when dimensionless, else NOCS."""
    return to_unit_box(points)[0] if dimensionless else nocs_normalize_points(points)


def medoid_index(probes: list[np.ndarray], rng: np.random.Generator) -> int:
    """Index of the instance with the lowest mean symmetric Chamfer distance to all others.

    Parameters
    ----------
    probes
        Small (P, 3) point sets, one per instance.
    rng
        Draws at most ``MEDOID_CANDIDATES`` candidates when there are more instances.
    """
    n = len(probes)
    trees = [cKDTree(p) for p in probes]
    candidates = (np.arange(n) if n <= MEDOID_CANDIDATES
                  else np.sort(rng.choice(n, MEDOID_CANDIDATES, replace=False)))
    scores = [np.mean([sum(chamfer_distance(probes[c], probes[j], trees[c], trees[j]))
                       for j in range(n) if j != c]) for c in candidates]
    return int(candidates[int(np.argmin(scores))])


def starting_yaw(probe: np.ndarray, reference_tree: cKDTree, reference: np.ndarray,
                 ) -> Similarity:
    """The quarter turn about y that best matches ``probe`` to the reference.

    The given orientation is kept unless another quarter turn is clearly closer (by
    ``YAW_MARGIN``), so a mis-oriented instance (handle at -x) is still pooled correctly.
    """
    scores = []
    for quarter in range(4):
        rotation = rotation_about_y(quarter * np.pi / 2)
        scores.append(sum(chamfer_distance(probe @ rotation.T, reference,
                                           tree_b=reference_tree)))
    best = int(np.argmin(scores))
    if best and scores[best] < YAW_MARGIN * scores[0]:
        return Similarity(1.0, rotation_about_y(best * np.pi / 2), np.zeros(3))
    return Similarity.identity()


def lloyd_kmeans(points: np.ndarray, init: np.ndarray, iterations: int,
                 rng: np.random.Generator, tol: float = 1e-6) -> np.ndarray:
    """Lloyd's k-means in 3-D with KD-tree assignment.

    Exactly the iterations of ``sklearn.cluster.KMeans(algorithm="lloyd")``, but each
    assignment is a KD-tree query over the centres (O(N log K)) instead of the dense N x K
    distances, which for 1024 centres is the difference between seconds and minutes.

    Parameters
    ----------
    points
        (N, 3) pooled points.
    init
        (K, 3) starting centres.
    iterations
        At most this many updates.
    rng
        Re-seeds an emptied cluster at a random point.
    tol
        Stop when no centre moves more than this.

    Returns
    -------
    (K, 3) float64 centres.
    """
    centres = np.array(init, dtype=np.float64)
    k = len(centres)
    for _ in range(iterations):
        labels = cKDTree(centres).query(points)[1]
        counts = np.bincount(labels, minlength=k)
        sums = np.stack([np.bincount(labels, points[:, d], minlength=k) for d in range(3)], 1)
        new = centres.copy()
        filled = counts > 0
        new[filled] = sums[filled] / counts[filled, None]
        if not filled.all():
            new[~filled] = points[rng.choice(len(points), int((~filled).sum()), replace=False)]
        shift = float(np.abs(new - centres).max())
        centres = new
        if shift < tol:
            break
    return centres


def project_to_surface(centres: np.ndarray, points: np.ndarray, tree: cKDTree,
                       neighbours: int) -> np.ndarray:
    """Move each centre onto the plane fitted to its ``neighbours`` closest pooled points.

    A k-means centre is a mean, so on a curved surface it sits inside; the projection puts it
    back on the surface the pooled points sample. (K, 3) -> (K, 3) float64.
    """
    index = tree.query(centres, neighbours)[1]
    local = points[index]  # (K, neighbours, 3)
    mean = local.mean(axis=1)
    spread = local - mean[:, None, :]
    covariance = np.einsum("kni,knj->kij", spread, spread)
    normal = np.linalg.eigh(covariance)[1][:, :, 0]  # smallest eigenvalue's vector
    offset = np.einsum("ki,ki->k", centres - mean, normal)
    return centres - offset[:, None] * normal


class KnowledgeGuidedModel:
    """Estimator of a category's KGM and mean-shape baseline from its instances.

    Parameters
    ----------
    points
        Np, the points of the model (1024 in KGNet and SPD).
    oversample
        k: each instance contributes ``points * k`` points (fewer when it has fewer).
    dimensionless
        Align per-axis unit-box shapes (undone at the end).
    gpa_iterations
        Rounds of align -> mean of correspondences.
    icp_iterations
        ICP refits per alignment (the first round; later rounds start from the last fit).
    kmeans_iterations
        Lloyd iterations at most.
    surface_neighbours
        Pooled points that define the local surface a centre is projected on.
    trim
        Share of pooled points farthest from the mean shape left out of the clustering (a
        misaligned instance or a part of one instance only); parts the instances share, such
        as a handle, stay.

    Attributes (after :meth:`fit`)
    ------------------------------
    model_
        (Np, 3) float32 KGM in the NOCS frame.
    baseline_
        (Np, 3) float32 mean-shape baseline in the NOCS frame.
    reference_index_
        Index of the medoid instance.
    alignments_
        Per instance, the :class:`Similarity` from its working-frame points to the reference.
    residuals_
        Per instance, the symmetric Chamfer distance to the reference after alignment.
    """

    def __init__(self, points: int = 1024, oversample: int = 2, dimensionless: bool = True,
                 gpa_iterations: int = 3, icp_iterations: int = 30, kmeans_iterations: int = 30,
                 surface_neighbours: int = 16, trim: float = 0.05):
        self.points = points
        self.oversample = oversample
        self.dimensionless = dimensionless
        self.gpa_iterations = gpa_iterations
        self.icp_iterations = icp_iterations
        self.kmeans_iterations = kmeans_iterations
        self.surface_neighbours = surface_neighbours
        self.trim = trim

    def fit(self, clouds: list[np.ndarray], symmetric: bool,
            rng: np.random.Generator) -> KnowledgeGuidedModel:
        """Build the model.

        Parameters
        ----------
        clouds
            Per instance, (N_i, 3) NOCS surface points, N_i >= ``points``; at least 2.
        symmetric
            The category is symmetric about y (rotation only about y).
        rng
            The only randomness: medoid candidates beyond ``MEDOID_CANDIDATES`` and re-seeding
            of emptied clusters.
        """
        if len(clouds) < 2:
            raise ValueError(f"a categorical model needs at least 2 instances, got {len(clouds)}")
        nocs = [even_subset(c, min(self.points * self.oversample, len(c))) for c in clouds]
        shapes = [frame_normalize(c, self.dimensionless) for c in nocs]
        probes = [even_subset(s, PROBE_POINTS) for s in shapes]
        sparse = [even_subset(s, min(ICP_POINTS, len(s))) for s in shapes]
        self.reference_index_ = medoid_index(probes, rng)
        reference = even_subset(shapes[self.reference_index_], self.points)
        tree = cKDTree(reference)
        alignments = [Similarity.identity() if symmetric else starting_yaw(p, tree, reference)
                      for p in probes]
        for round_ in range(self.gpa_iterations):
            iterations = self.icp_iterations if round_ == 0 else max(3, self.icp_iterations // 4)
            fits = [icp_similarity(s, reference, symmetric, a, iterations, tree)
                    for s, a in zip(sparse, alignments, strict=True)]
            alignments = [f[0] for f in fits]
            aligned = [a.apply(s) for a, s in zip(alignments, shapes, strict=True)]
            reference = frame_normalize(
                np.mean([bidirectional_targets(reference, a) for a in aligned], axis=0),
                self.dimensionless)
            tree = cKDTree(reference)
        self.alignments_ = alignments
        self.residuals_ = [f[1] for f in fits]

        # Back to each instance's own NOCS shape, keeping only the refined rotation: the
        # working frame served the correspondences; the model lives where instances live.
        posed = [nocs_normalize_points(c @ a.rotation.T)
                 for c, a in zip(nocs, alignments, strict=True)]
        baseline = nocs_normalize_points(np.mean(
            [bidirectional_targets(reference, a, values=p)
             for a, p in zip(aligned, posed, strict=True)], axis=0))
        pooled = np.concatenate(posed)
        if self.trim > 0:
            distance = cKDTree(baseline).query(pooled)[0]
            pooled = pooled[distance <= np.quantile(distance, 1.0 - self.trim)]
        centres = lloyd_kmeans(pooled, baseline, self.kmeans_iterations, rng)
        centres = project_to_surface(centres, pooled, cKDTree(pooled), self.surface_neighbours)
        self.model_ = nocs_normalize_points(centres).astype(np.float32)
        self.baseline_ = baseline.astype(np.float32)
        return self

"""Benchmark of ``kgdata prior`` on procedural instances: cost against the number of instances.

For n = 10, 50, 200 instances of each category (procedural, :mod:`kgdata.synth.shapes`, 2048
surface points each as ``kgdata normalize`` writes them) at Np = 1024, prints the seconds of the
categorical model (KGM) and of the DPM, the growth per instance, and the ratio against a
straightforward baseline run on the same instances in the same run: brute-force closest points
(dense distance matrices) in the medoid search, ICP and correspondences, and scikit-learn's
``KMeans`` (k-means++ start) for the clustering.

    .venv/bin/python bench/prior.py [--categories mug can] [--sizes 10 50 200] [--baseline-max 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.distance import cdist
from sklearn.cluster import KMeans

from kgdata.categories import is_symmetric
from kgdata.geometry import nocs_normalize_points
from kgdata.mesh.sample import sample_points_with_normals
from kgdata.prior.dpm import instance_deltas
from kgdata.prior.kgm import KnowledgeGuidedModel, even_subset, to_unit_box
from kgdata.prior.registration import fit_similarity
from kgdata.seeding import unit_rng
from kgdata.synth.shapes import generate_instance


def procedural_clouds(category: str, n: int, points: int = 2048) -> list[np.ndarray]:
    """(points, 3) NOCS surface points of n procedural instances."""
    clouds = []
    for k in range(n):
        rng = unit_rng(0, "bench-prior", f"{category}/{k}")
        mesh = generate_instance(category, rng)
        mesh.vertices = nocs_normalize_points(np.asarray(mesh.vertices))
        clouds.append(sample_points_with_normals(mesh, points, rng)[:, :3].astype(np.float64))
    return clouds


def _nearest(queries: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    distances = cdist(queries, points)
    index = distances.argmin(axis=1)
    return distances[np.arange(len(queries)), index], index


def baseline_kgm(clouds: list[np.ndarray], symmetric: bool, points: int = 1024,
                 seed: int = 0) -> np.ndarray:
    """The same method written the straightforward way: dense distances and sklearn KMeans."""
    shapes = [to_unit_box(c)[0] for c in clouds]
    scores = [np.mean([_nearest(a, b)[0].mean() + _nearest(b, a)[0].mean()
                       for b in shapes if b is not a]) for a in shapes]
    reference = even_subset(shapes[int(np.argmin(scores))], points)
    aligned = []
    for _ in range(3):
        aligned = []
        for shape in shapes:
            moved = shape
            for _ in range(30):
                forward = _nearest(moved, reference)[1]
                reverse = _nearest(reference, moved)[1]
                fit = fit_similarity(np.concatenate([shape, shape[reverse]]),
                                     np.concatenate([reference[forward], reference]), symmetric)
                moved = fit.apply(shape)
            aligned.append(moved)
        reference = to_unit_box(np.mean([a[_nearest(reference, a)[1]] for a in aligned],
                                        axis=0))[0]
    pooled = np.concatenate([nocs_normalize_points(c) for c in clouds])
    kmeans = KMeans(points, n_init=1, max_iter=30, random_state=seed).fit(pooled)
    return nocs_normalize_points(kmeans.cluster_centers_)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--categories", nargs="+", default=["mug", "can"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[10, 50, 200])
    parser.add_argument("--baseline-max", type=int, default=50,
                        help="run the baseline for n up to this (it grows much faster)")
    args = parser.parse_args()
    for category in args.categories:
        clouds = procedural_clouds(category, max(args.sizes))
        symmetric = is_symmetric(category)
        per_instance = {}
        for n in args.sizes:
            subset = clouds[:n]
            start = time.perf_counter()
            estimator = KnowledgeGuidedModel().fit(subset, symmetric, unit_rng(0, "prior", n))
            kgm = time.perf_counter() - start
            start = time.perf_counter()
            instance_deltas(estimator.model_.astype(np.float64), subset)
            dpm = time.perf_counter() - start
            per_instance[n] = (kgm + dpm) / n
            line = (f"{category:7s} n={n:4d}  KGM {kgm:7.2f} s  DPM {dpm:7.2f} s  total "
                    f"{kgm + dpm:7.2f} s  ({1000 * per_instance[n]:6.1f} ms/instance)")
            if n <= args.baseline_max:
                start = time.perf_counter()
                baseline_kgm(subset, symmetric)
                base = time.perf_counter() - start
                line += f"  baseline KGM {base:7.2f} s  ratio baseline/kgdata {base / kgm:5.1f}x"
            print(line, flush=True)
        sizes = sorted(per_instance)
        growth = per_instance[sizes[-1]] / per_instance[sizes[0]]
        print(f"{category:7s} cost per instance at n={sizes[-1]} / at n={sizes[0]}: {growth:.2f} "
              "(1 = linear growth)")


if __name__ == "__main__":
    main()

"""Benchmark of ``kgdata prior`` on procedural instances: cost against the number of instances.

For n = 10, 50, 200 instances of each category (procedural, :mod:`kgdata.shapes.procedural`, 2048
surface points each as ``kgdata normalize`` writes them) at Np = 1024, prints the seconds of the
categorical model (KGM) and of the DPM, the growth per instance, and, in the same run and the
same unit (seconds on one core), a baseline on the same instances and its ratio to kgdata:

- **KGM**: the same method as a practitioner writes it with the standard tools: scipy
  ``cKDTree`` for every closest-point search (each instance's tree built once for the medoid
  search, the reference's once per alignment round), ICP on the full clouds, and scikit-learn's
  ``KMeans(algorithm="lloyd", n_init=1)`` started from the mean shape, as kgdata starts its own
  Lloyd's; scikit-learn limited to one thread, like kgdata. It is the fair comparison because
  each step is the library call anyone would reach for, with its structures built once; what
  remains is kgdata's method (subsampled ICP and probes) and its k-means.
- **k-means alone**: kgdata's KD-tree Lloyd's (:func:`kgdata.prior.kgm.lloyd_kmeans`) and
  scikit-learn's ``KMeans`` from the same start on the same pooled points, the same number of
  iterations at most (``tol=0``: both stop when the assignment no longer changes), which gives
  the same centres (``tests/test_prior.py``).

    .venv/bin/python bench/prior.py [--categories mug can] [--sizes 10 50 200] [--baseline-max 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from kgdata.categories import is_symmetric
from kgdata.geometry import nocs_normalize_points
from kgdata.mesh.sample import sample_points_with_normals
from kgdata.prior.dpm import instance_deltas
from kgdata.prior.kgm import KnowledgeGuidedModel, even_subset, lloyd_kmeans, to_unit_box
from kgdata.prior.registration import fit_similarity
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance


def procedural_clouds(category: str, n: int, points: int = 2048) -> list[np.ndarray]:
    """(points, 3) NOCS surface points of n procedural instances."""
    clouds = []
    for k in range(n):
        rng = unit_rng(0, "bench-prior", f"{category}/{k}")
        mesh = generate_instance(category, rng)
        mesh.vertices = nocs_normalize_points(np.asarray(mesh.vertices))
        clouds.append(sample_points_with_normals(mesh, points, rng)[:, :3].astype(np.float64))
    return clouds


def baseline_kgm(clouds: list[np.ndarray], symmetric: bool, points: int = 1024,
                 iterations: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same method as a practitioner writes it: KD-trees, ICP, scikit-learn KMeans.

    Returns the model (points, 3), and the pooled points and mean shape the clustering
    started from (for the k-means comparison).
    """
    shapes = [to_unit_box(c)[0] for c in clouds]
    trees = [cKDTree(s) for s in shapes]
    scores = [np.mean([tb.query(a)[0].mean() + ta.query(b)[0].mean()
                       for b, tb in zip(shapes, trees, strict=True) if b is not a])
              for a, ta in zip(shapes, trees, strict=True)]
    reference = even_subset(shapes[int(np.argmin(scores))], points)
    aligned = []
    for _ in range(3):
        reference_tree = cKDTree(reference)
        aligned = []
        for shape in shapes:
            moved = shape
            for _ in range(30):
                forward = reference_tree.query(moved)[1]
                reverse = cKDTree(moved).query(reference)[1]
                fit = fit_similarity(np.concatenate([shape, shape[reverse]]),
                                     np.concatenate([reference[forward], reference]), symmetric)
                moved = fit.apply(shape)
            aligned.append(moved)
        reference = to_unit_box(np.mean([a[cKDTree(a).query(reference)[1]] for a in aligned],
                                        axis=0))[0]
    pooled = np.concatenate([nocs_normalize_points(c) for c in clouds])
    nocs = [nocs_normalize_points(c) for c in clouds]
    start = nocs_normalize_points(reference)
    mean_shape = nocs_normalize_points(np.mean([c[cKDTree(c).query(start)[1]] for c in nocs],
                                               axis=0))
    with threadpool_limits(1):
        kmeans = sklearn_kmeans(pooled, mean_shape, iterations)
    return nocs_normalize_points(kmeans.cluster_centers_), pooled, mean_shape


def sklearn_kmeans(points: np.ndarray, init: np.ndarray, iterations: int) -> KMeans:
    """scikit-learn's Lloyd's from ``init`` (K, 3), at most ``iterations``, to convergence."""
    return KMeans(len(init), init=init, n_init=1, max_iter=iterations, tol=0.0,
                  algorithm="lloyd").fit(points)


def timed(function, *args):
    start = time.perf_counter()
    out = function(*args)
    return out, time.perf_counter() - start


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
                (_, pooled, mean_shape), base = timed(baseline_kgm, subset, symmetric)
                line += (f"\n{'':7s}        baseline KGM {base:7.2f} s  kgdata KGM {kgm:7.2f} s  "
                         f"ratio baseline/kgdata {base / kgm:5.1f}x")
                _, ours = timed(lloyd_kmeans, pooled, mean_shape, 30, unit_rng(0, "bench", n))
                with threadpool_limits(1):
                    _, theirs = timed(sklearn_kmeans, pooled, mean_shape, 30)
                line += (f"\n{'':7s}        k-means on {len(pooled)} points, K={len(mean_shape)}:"
                         f" scikit-learn {theirs:6.2f} s  kgdata {ours:6.2f} s  "
                         f"ratio {theirs / ours:5.1f}x")
            print(line, flush=True)
        sizes = sorted(per_instance)
        growth = per_instance[sizes[-1]] / per_instance[sizes[0]]
        print(f"{category:7s} cost per instance at n={sizes[-1]} / at n={sizes[0]}: {growth:.2f} "
              "(1 = linear growth)")


if __name__ == "__main__":
    main()

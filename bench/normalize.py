"""Benchmark of ``kgdata normalize`` on every real mesh of the test data set.

Prints instances per second on 1 and 2 workers, the share of time in load, repair, orientation
and sampling, the cost per 20k faces, and the ratio against a straightforward baseline run on
the same meshes in the same process: default trimesh loading (materials and textures), a KD-tree
rebuilt for every candidate rotation, a yaw search at the fine step over the full turn, and
farthest point sampling in a Python loop.

    .venv/bin/python bench/normalize.py [--data ../shared/data] [--limit N]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from kgdata.categories import is_symmetric
from kgdata.config import NormalizeConfig
from kgdata.geometry import axis_aligned_rotations, nocs_normalize_points, rotation_about_y
from kgdata.mesh.load import candidate_files, discover_instances
from kgdata.mesh.normalize import normalize_dataset
from kgdata.synth.templates import canonical_templates


def baseline_instance(source, points: int = 2048) -> None:
    """Normalise one instance the straightforward way (no output files)."""
    files, _ = candidate_files(source)
    mesh = trimesh.util.concatenate([trimesh.load(f, force="mesh") for f in files])
    trimesh.repair.fix_normals(mesh)
    samples = nocs_normalize_points(mesh.sample(2048, seed=0))
    templates = canonical_templates(source.category, 2048)
    if templates:
        def score(rotation):
            rotated = samples @ rotation.T
            tree = cKDTree(rotated)
            return min(cKDTree(t).query(rotated)[0].mean() + tree.query(t)[0].mean()
                       for t in templates)
        best = min(axis_aligned_rotations(), key=score)
        if not is_symmetric(source.category):
            min((rotation_about_y(a) @ best for a in np.radians(np.arange(0, 360, 2))), key=score)
    dense = mesh.sample(4 * points, seed=0)
    chosen = [0]
    distance = np.linalg.norm(dense - dense[0], axis=1)
    for _ in range(points - 1):
        chosen.append(int(distance.argmax()))
        distance = np.minimum(distance, np.linalg.norm(dense - dense[chosen[-1]], axis=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path(os.environ.get(
        "KGDATA_TEST_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")))
    parser.add_argument("--limit", type=int, default=None, help="baseline on the first N only")
    args = parser.parse_args()
    meshes = args.data / "meshes"
    sources = discover_instances(meshes)
    print(f"{len(sources)} instances from {meshes}")

    results = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            report = normalize_dataset(meshes, Path(out), NormalizeConfig(), workers=workers)
            seconds = time.perf_counter() - start
        results[workers] = (seconds, report)
        print(f"kgdata  workers={workers}: {seconds:7.2f} s  "
              f"{len(sources) / seconds:6.2f} instances/s  "
              f"(done {report['counts']['done']}, failed {report['counts']['failed']})")

    seconds, report = results[1]
    steps = ("load", "repair", "orient", "sample")
    totals = {s: sum(t.get(s, 0.0) for t in report["timings"].values()) for s in steps}
    all_steps = sum(totals.values())
    print("share of time (1 worker): " + ", ".join(
        f"{s} {100 * totals[s] / all_steps:4.1f}%" for s in steps))

    faces = {}
    with tempfile.TemporaryDirectory() as out:  # faces per instance from a quick run
        normalize_dataset(meshes, Path(out), NormalizeConfig(), workers=2)
        for meta in Path(out).glob("*/*/meta.json"):
            data = json.loads(meta.read_text())
            faces[f"{data['category']}/{data['instance']}"] = data["faces"]
    large = [(sum(t.values()), faces[k]) for k, t in report["timings"].items()
             if faces[k] >= 10000]
    per_20k = [seconds * 20000 / n for seconds, n in large]
    print(f"meshes with >= 10k faces ({len(large)}): seconds per 20k faces per core "
          f"median {np.median(per_20k):.3f}, max {np.max(per_20k):.3f} (goal < 1)")

    subset = sources[: args.limit] if args.limit else sources
    start = time.perf_counter()
    for source in subset:
        baseline_instance(source)
    baseline = time.perf_counter() - start
    kgdata_subset = sum(sum(report["timings"][s.key].values()) for s in subset
                        if s.key in report["timings"])
    print(f"baseline (1 process): {baseline:7.2f} s for {len(subset)} instances, "
          f"{len(subset) / baseline:6.2f} instances/s")
    print(f"ratio baseline / kgdata (1 worker, same instances, compute only): "
          f"{baseline / kgdata_subset:5.1f}x")
    print(f"ratio baseline / kgdata (2 workers, wall, all files written): "
          f"{baseline * len(sources) / len(subset) / results[2][0]:5.1f}x")


if __name__ == "__main__":
    main()

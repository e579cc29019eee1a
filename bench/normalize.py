"""Benchmark of ``kgdata normalize`` on every real mesh of the test data set.

Prints instances per second on 1 and 2 workers, the share of time in load, repair, orientation
and sampling, the cost per 20k faces, and the ratio against a baseline run on the same meshes
in the same process, in the same unit (seconds of compute per instance, one core).

The baseline is what a practitioner writes with the usual libraries: default trimesh loading
(materials and textures), the 24 axis-aligned rotations and a yaw search at a fine step over the
full turn scored by Chamfer distance to the category templates with scipy KD-trees built once
(the templates' and the samples'; the other direction queries the samples' tree with the
inversely rotated template), and farthest point sampling by open3d
(``PointCloud.farthest_point_down_sample``). It is the fair comparison because each step uses
the standard library call for the job with its structures built once; what remains is kgdata's
method (fewer rotations scored, smaller probes), not a handicap given to the baseline.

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
import open3d as o3d
import trimesh
from scipy.spatial import cKDTree

from kgdata.batch.executors import LocalExecutor
from kgdata.categories import is_symmetric
from kgdata.config import NormalizeConfig
from kgdata.geometry import axis_aligned_rotations, nocs_normalize_points, rotation_about_y
from kgdata.mesh.load import candidate_files, discover_instances
from kgdata.normalize.stage import run_normalize
from kgdata.shapes.templates import canonical_templates


def baseline_instance(source, points: int = 2048) -> None:
    """Normalise one instance the way a practitioner would (no output files)."""
    files, _ = candidate_files(source)
    mesh = trimesh.util.concatenate([trimesh.load(f, force="mesh") for f in files])
    trimesh.repair.fix_normals(mesh)
    samples = nocs_normalize_points(mesh.sample(2048, seed=0))
    templates = canonical_templates(source.category, 2048)
    if templates:
        sample_tree = cKDTree(samples)
        template_trees = [cKDTree(t) for t in templates]

        def score(rotation):
            # nearest rotated sample of a template point t = nearest sample of R^T t (t @ R)
            rotated = samples @ rotation.T
            return min(tree.query(rotated)[0].mean() + sample_tree.query(t @ rotation)[0].mean()
                       for t, tree in zip(templates, template_trees, strict=True))
        best = min(axis_aligned_rotations(), key=score)
        if not is_symmetric(source.category):
            min((rotation_about_y(a) @ best for a in np.radians(np.arange(0, 360, 2))), key=score)
    dense = mesh.sample(4 * points, seed=0)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dense))
    cloud.farthest_point_down_sample(points)


def subset_folder(sources, folder: Path) -> Path:
    """``folder/<category>/<instance>`` links to the sources' folders or files."""
    for source in sources:
        link = folder / source.category / source.root.name
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(source.root.resolve())
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path(os.environ.get(
        "KGDATA_TEST_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")))
    parser.add_argument("--limit", type=int, default=None,
                        help="the first N instances only (both sides)")
    args = parser.parse_args()
    meshes = args.data / "meshes"
    sources = discover_instances(meshes)
    if args.limit:
        sources = sources[:: max(1, len(sources) // args.limit)][: args.limit]  # every category
        meshes = subset_folder(sources, Path(tempfile.mkdtemp()) / "meshes")
        sources = discover_instances(meshes)
    print(f"{len(sources)} instances from {meshes}")

    results, faces = {}, {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            report = run_normalize(NormalizeConfig(), meshes, Path(out), LocalExecutor(workers))
            seconds = time.perf_counter() - start
            for meta in Path(out).glob("*/*/meta.json"):  # faces per instance
                data = json.loads(meta.read_text())
                faces[f"{data['category']}/{data['instance']}"] = data["faces"]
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

    large = [(sum(t.values()), faces[k]) for k, t in report["timings"].items()
             if faces.get(k, 0) >= 10000]
    per_20k = [seconds * 20000 / n for seconds, n in large]
    if per_20k:
        print(f"meshes with >= 10k faces ({len(large)}): seconds per 20k faces per core "
              f"median {np.median(per_20k):.3f}, max {np.max(per_20k):.3f} (goal < 1)")

    # the same instances on both sides: those kgdata normalised (it refuses broken files)
    failed = {f["key"] for f in report["failed"]}
    done = [s for s in sources if s.key not in failed]
    start = time.perf_counter()
    for source in done:
        baseline_instance(source)
    baseline = time.perf_counter() - start
    kgdata_compute = sum(sum(report["timings"][s.key].values()) for s in done)
    print(f"baseline (1 process): {baseline:7.2f} s for {len(done)} instances, "
          f"{len(done) / baseline:6.2f} instances/s")
    print(f"kgdata   (1 worker, compute only): {kgdata_compute:7.2f} s, "
          f"{len(done) / kgdata_compute:6.2f} instances/s")
    print(f"ratio baseline / kgdata (1 worker, same instances, compute only): "
          f"{baseline / kgdata_compute:5.1f}x")
    print(f"ratio baseline / kgdata (2 workers, wall, all files written): "
          f"{baseline * len(sources) / len(done) / results[2][0]:5.1f}x")

if __name__ == "__main__":
    main()

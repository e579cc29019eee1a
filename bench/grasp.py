"""Grasp stage benchmarks: kgdata against what a practitioner runs instead, in one run.

(a) Object labels, candidates/s. Baseline: the per-candidate evaluation of GraspNet's
    labelling toolbox (dex-net), written here from its definition: a signed-distance grid of
    the object built once (dex-net's ``Sdf3D``; trilinear interpolation with scipy's
    ``RegularGridInterpolator``), each jaw stepping along its half-line until the SDF changes
    sign (``find_contact``), the contact normal from the SDF gradient, then a loop over the ten
    mu levels testing both friction cones (``PointGraspMetrics3D.force_closure``). kgdata:
    :func:`kgdata.grasp.objects.label_points` on the full grid (300 x 12 x 4, per-depth
    contacts, closed-form mu, and self-collision, which the baseline does not even do), on 1
    and 2 processes. Both report candidates per second on the same object.
(b) Scene collision, grasps/s. Baselines: graspnet-baseline's ``ModelFreeCollisionDetector``
    (every grasp against the voxelised scene cloud, numpy, written from its definition) and
    trimesh's ``CollisionManager`` with the obstacles added once and
    ``in_collision_single(gripper_mesh, transform)`` per grasp (its standard call). kgdata:
    :class:`kgdata.grasp.collision.SceneCollider` (cached FCL objects, exact half-space table).
(c) Optional (``--object``): the whole ``grasp objects`` stage on a 3,500-point object on 2
    workers (goal: under 10 minutes).

Run: ``.venv/bin/python bench/grasp.py [--object]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh
from scipy.interpolate import RegularGridInterpolator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kgdata.batch.executors import LocalExecutor  # noqa: E402
from kgdata.config import GraspObjectsConfig  # noqa: E402
from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles  # noqa: E402
from kgdata.grasp.collision import SceneCollider  # noqa: E402
from kgdata.grasp.gripper import PRESETS, gripper_geometry  # noqa: E402
from kgdata.grasp.labels import label_points, prepare_object  # noqa: E402
from kgdata.grasp.stage import run_grasp_objects  # noqa: E402
from kgdata.shapes.procedural import generate_instance  # noqa: E402
from tests.grasp_fixtures import make_model  # noqa: E402

GEOMETRY = gripper_geometry(PRESETS["graspnet"])
CONFIG = GraspObjectsConfig()
LEVELS = np.round(np.arange(1, 11) * 0.1, 10)


def bench_object() -> trimesh.Trimesh:
    """A procedural mug at metric size (about 10 cm), the same for every run."""
    mesh = generate_instance("mug", np.random.default_rng(7))
    mesh.apply_scale(0.1 / np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # z up
    return mesh


# --- (a) object labels ------------------------------------------------------------------------

class DexnetStyleLabeller:
    """GraspNet's toolbox per candidate: SDF grid, a line search per jaw, a loop over mu."""

    def __init__(self, mesh: trimesh.Trimesh, resolution: float = 0.002, padding: float = 0.06):
        lo, hi = mesh.bounds[0] - padding, mesh.bounds[1] + padding
        axes = [np.arange(a, b + resolution, resolution) for a, b in zip(lo, hi, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        scene = o3d.t.geometry.RaycastingScene()  # the SDF grid, built once
        scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
        sdf = scene.compute_signed_distance(o3d.core.Tensor(grid.astype(np.float32))).numpy()
        sdf = sdf.reshape([len(a) for a in axes])
        self.sdf = RegularGridInterpolator(axes, sdf, bounds_error=False, fill_value=1.0)
        self.resolution = resolution

    def contact(self, start: np.ndarray, direction: np.ndarray, travel: float):
        """First zero crossing stepping from ``start`` along ``direction`` over ``travel``."""
        steps = np.arange(0.0, travel + 1e-12, self.resolution / 2)
        before = None
        for t in steps:  # dex-net steps point by point
            value = float(self.sdf(start + t * direction)[0])
            if value <= 0:
                if before is None:
                    return None  # started inside
                t0 = t - self.resolution / 2
                return start + (t0 + before / (before - value) * self.resolution / 2) * direction
            before = value
        return None

    def normal(self, point: np.ndarray) -> np.ndarray:
        h = self.resolution / 2
        grad = np.array([float(self.sdf(point + h * e)[0] - self.sdf(point - h * e)[0])
                         for e in np.eye(3)])
        return grad / np.linalg.norm(grad)

    def mu(self, centre: np.ndarray, closing: np.ndarray, opening: float) -> float:
        c1 = self.contact(centre + closing * opening / 2, -closing, opening / 2)
        c2 = self.contact(centre - closing * opening / 2, closing, opening / 2)
        if c1 is None or c2 is None:
            return -1.0
        n1, n2 = -self.normal(c1), -self.normal(c2)
        for level in LEVELS:  # dex-net's force_closure at each friction level
            closed = True
            for normal, here, other in ((n1, c1, c2), (n2, c2, c1)):
                line = other - here
                if np.arccos(np.clip(normal @ line / np.linalg.norm(line), -1, 1)) \
                        > np.arctan(level):
                    closed = False
            if closed:
                return level
        return -1.0


def _label_block(args):
    mesh, points = args
    obj = prepare_object(mesh, CONFIG, np.random.default_rng(0), "bench")
    clock = time.perf_counter()
    size = label_points(obj, points, CONFIG, GEOMETRY)["scores"].size
    return size, time.perf_counter() - clock


def bench_labels(mesh: trimesh.Trimesh) -> None:
    obj = prepare_object(mesh, CONFIG, np.random.default_rng(0), "bench")
    points = obj.grasp_points[:: max(1, len(obj.grasp_points) // 64)][:64]
    rotations = grasp_rotations(fibonacci_views(CONFIG.views), inplane_angles(CONFIG.angles))
    rng = np.random.default_rng(1)
    n = 400
    i = rng.integers(len(points), size=n)
    v, a = rng.integers(CONFIG.views, size=n), rng.integers(CONFIG.angles, size=n)
    d = rng.integers(len(CONFIG.depths), size=n)
    clock = time.perf_counter()
    baseline = DexnetStyleLabeller(obj.mesh)
    build = time.perf_counter() - clock
    clock = time.perf_counter()
    for k in range(n):
        rotation = rotations[v[k], a[k]]
        baseline.mu(points[i[k]] + CONFIG.depths[d[k]] * rotation[:, 0], rotation[:, 1],
                    GEOMETRY.max_width)
    theirs = n / (time.perf_counter() - clock)
    clock = time.perf_counter()
    total = label_points(obj, points[:16], CONFIG, GEOMETRY)["scores"].size
    ours_1 = total / (time.perf_counter() - clock)
    halves = [(mesh, points[:32]), (mesh, points[32:64])]
    with ProcessPoolExecutor(2) as pool:  # each worker prepares the object, then is timed
        done = list(pool.map(_label_block, halves))
    ours_2 = sum(size for size, _ in done) / max(seconds for _, seconds in done)
    print("(a) object labels, candidates/s (same mug, GraspNet grid 300 x 12 x 4)")
    print(f"    baseline, dex-net-style toolbox per candidate: {theirs:12,.0f}/s "
          f"(SDF grid built once in {build:.1f} s, not counted)")
    print(f"    kgdata label_points, 1 process:               {ours_1:12,.0f}/s "
          f"({ours_1 / theirs:,.0f}x)")
    print(f"    kgdata label_points, 2 processes:             {ours_2:12,.0f}/s "
          f"({ours_2 / theirs:,.0f}x; goal >= 200,000/s)")


# --- (b) scene collision ----------------------------------------------------------------------

def detector_collisions(cloud: np.ndarray, rotations: np.ndarray, origins: np.ndarray,
                        widths: np.ndarray, depths: np.ndarray, voxel: float = 0.005,
                        approach_dist: float = 0.05) -> np.ndarray:
    """graspnet-baseline's ModelFreeCollisionDetector, written from its definition."""
    keys = np.floor(cloud / voxel).astype(np.int64)
    cloud = cloud[np.unique(keys, axis=0, return_index=True)[1]]
    finger_width, finger_length, height = 0.01, 0.06, 0.02
    hit = np.zeros(len(origins), bool)
    for start in range(0, len(origins), 256):  # batches, as the detector's tensors
        end = start + 256
        q = np.einsum("cij,cni->cnj", rotations[start:end],
                      cloud[None] - origins[start:end, None])
        d = depths[start:end, None]
        w = widths[start:end, None] / 2
        slab = np.abs(q[..., 2]) < height / 2
        along = (q[..., 0] > d - finger_length) & (q[..., 0] < d)
        left = slab & along & (q[..., 1] > -(w + finger_width)) & (q[..., 1] < -w)
        right = slab & along & (q[..., 1] < w + finger_width) & (q[..., 1] > w)
        bottom = slab & (np.abs(q[..., 1]) < w + finger_width) \
            & (q[..., 0] <= d - finger_length) & (q[..., 0] > d - finger_length - finger_width)
        shifting = slab & (np.abs(q[..., 1]) < w + finger_width) \
            & (q[..., 0] <= d - finger_length - finger_width) \
            & (q[..., 0] > d - finger_length - finger_width - approach_dist)
        hit[start:end] = (left | right | bottom | shifting).any(axis=1)
    return hit


def bench_scene(mesh: trimesh.Trimesh) -> None:
    rng = np.random.default_rng(2)
    obstacles = []
    for k in range(5):
        pose = np.eye(4)
        pose[:3, 3] = [0.12 * (k % 3) - 0.12, 0.12 * (k // 3) - 0.06, -mesh.bounds[0][2]]
        obstacles.append((mesh, pose))
    plane = (np.array([0.0, 0.0, 1.0]), 0.0)
    collider = SceneCollider(GEOMETRY, obstacles, plane)
    surface = np.vstack([trimesh.sample.sample_surface(m, 20_000, seed=3)[0] + p[:3, 3]
                         for m, p in obstacles])
    n = 2000
    anchors = surface[rng.integers(len(surface), size=n)]
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    rotations = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    rotations[np.linalg.det(rotations) < 0, :, 2] *= -1
    widths = rng.integers(20, 100, n) / 1000.0
    depths = rng.choice(CONFIG.depths, n)
    manager = trimesh.collision.CollisionManager()
    for k, (m, pose) in enumerate(obstacles):
        manager.add_object(f"o{k}", m, pose)  # built once
    count = 300
    clock = time.perf_counter()
    for c in range(count):
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rotations[c], anchors[c]
        manager.in_collision_single(GEOMETRY.surface(widths[c], depths[c]), transform)
    trimesh_rate = count / (time.perf_counter() - clock)
    table = np.stack(np.meshgrid(np.arange(-0.3, 0.3, 0.005), np.arange(-0.3, 0.3, 0.005),
                                 [0.0]), axis=-1).reshape(-1, 3)
    cloud = np.vstack([surface, table])
    clock = time.perf_counter()
    detector_collisions(cloud, rotations[:count], anchors[:count], widths[:count],
                        depths[:count])
    detector_rate = count / (time.perf_counter() - clock)
    clock = time.perf_counter()
    collider.collide(rotations, anchors, widths, depths)
    ours = n / (time.perf_counter() - clock)
    print("(b) scene collision, grasps/s (5 mugs on a table, random grasps at the surface)")
    print(f"    baseline, point-cloud detector (graspnet-baseline): {detector_rate:10,.0f}/s")
    print(f"    baseline, trimesh CollisionManager (built once):    {trimesh_rate:10,.0f}/s")
    print(f"    kgdata SceneCollider (cached FCL, exact table):     {ours:10,.0f}/s "
          f"({ours / detector_rate:.1f}x the detector, {ours / trimesh_rate:.1f}x trimesh)")


def bench_stage(mesh: trimesh.Trimesh) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        models = Path(tmp) / "models"
        big = mesh.copy()
        big.apply_scale(2.1)  # about 3,500 grasp points at 5 mm
        make_model(models, "mug", "bench", big)
        clock = time.perf_counter()
        report = run_grasp_objects(CONFIG, models, Path(tmp) / "labels", LocalExecutor(2))
        seconds = time.perf_counter() - clock
        points = report["instances"]["mug/bench"]["points"]
        print(f"(c) grasp objects stage, {points} points x 14,400 candidates on 2 workers: "
              f"{seconds:.0f} s ({report['candidates'] / seconds:,.0f} candidates/s; goal for "
              "3,500 points: < 600 s)")
        # the camera25 recipe's object labels: its 1,000 models at this size and rate
        print(f"    camera25 grasp objects (1,000 such models): "
              f"{1000 * 2 * seconds / 3600:,.0f} core-hours")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", action="store_true", help="also run (c), ~2 minutes")
    args = parser.parse_args()
    mesh = bench_object()
    bench_labels(mesh)
    bench_scene(mesh)
    if args.object:
        bench_stage(mesh)


if __name__ == "__main__":
    main()

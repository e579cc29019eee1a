"""Grasp stage benchmarks, side by side on the same object and scene (not a timed test).

(a) object labels: candidates/s of ``label_points`` (contacts once, closed-form mu) on one and
    two processes, against a dexnet-style baseline that recomputes the contacts for every mu
    level and tests each cone;
(b) scene collision: FCL checks/s with cached objects (``SceneCollider``) against
    ``trimesh.collision.CollisionManager.in_collision_single`` per candidate;
(c) a 5-object frame's ``grasp scenes`` time (GraspNet grid, coarse grasp points).

Run: ``.venv/bin/python bench/grasp.py``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kgdata.config import GraspObjectsConfig, GraspScenesConfig, NormalizeConfig  # noqa: E402
from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles  # noqa: E402
from kgdata.grasp.collision import SceneCollider  # noqa: E402
from kgdata.grasp.contacts import closing_contacts  # noqa: E402
from kgdata.grasp.force_closure import FRICTION_LEVELS  # noqa: E402
from kgdata.grasp.gripper import PRESETS, gripper_geometry  # noqa: E402
from kgdata.grasp.objects import ObjectJob, grasp_objects, label_points, prepared  # noqa: E402
from kgdata.grasp.scenes import grasp_scenes  # noqa: E402
from kgdata.mesh.normalize import normalize_dataset  # noqa: E402
from tests.grasp_fixtures import on_table, write_scene  # noqa: E402

GRIPPER = PRESETS["graspnet"]
CONFIG = GraspObjectsConfig()


def _job(models: Path) -> ObjectJob:
    return ObjectJob(models / "mug" / "mug_001", models.parent / "labels", CONFIG,
                     GRIPPER.model_dump(mode="json"))


def _label(args: tuple[str, int, int]) -> int:
    models, start, stop = args
    obj = prepared(_job(Path(models)))
    return label_points(obj, obj.grasp_points[start:stop], CONFIG,
                        gripper_geometry(GRIPPER))["scores"].size


def dexnet_style(obj, points, geometry) -> int:
    """Baseline: contacts recomputed for each mu level, each friction cone tested."""
    views = fibonacci_views(CONFIG.views)
    rotations = grasp_rotations(views, inplane_angles(CONFIG.angles))
    n = len(points)
    centres = points[:, None, None] + CONFIG.contact_depth * rotations[None, ..., 0]
    centres = centres.reshape(-1, 3)
    directions = np.broadcast_to(rotations[None, ..., 1], (n, *rotations.shape[:2], 3))
    directions = directions.reshape(-1, 3)
    label = np.full(len(centres), -1.0)
    for mu in FRICTION_LEVELS[::-1]:
        contacts = closing_contacts(obj.rays, centres, directions, geometry.max_width)
        limit = np.cos(np.arctan(mu))
        closed = contacts.valid & (contacts.cos_pos >= limit) & (contacts.cos_neg >= limit)
        label[closed] = mu
    # the same collision work as ours, once
    label_points(obj, points, CONFIG, geometry)
    return len(centres) * len(CONFIG.depths)


def bench_objects(models: Path) -> None:
    obj = prepared(_job(models))
    geometry = gripper_geometry(GRIPPER)
    points = obj.grasp_points[:24]
    clock = time.perf_counter()
    ours = label_points(obj, points, CONFIG, geometry)["scores"].size
    ours_rate = ours / (time.perf_counter() - clock)
    clock = time.perf_counter()
    base = dexnet_style(obj, points[:8], geometry)
    base_rate = base / (time.perf_counter() - clock)
    blocks = [(str(models), s, s + 32) for s in range(0, 128, 32)]
    with ProcessPoolExecutor(2) as pool:
        list(pool.map(_label, blocks[:2]))  # warm the workers (imports, sampling, BVH)
        clock = time.perf_counter()
        total = sum(pool.map(_label, blocks))
        two_rate = total / (time.perf_counter() - clock)
    print(f"(a) object labels, {len(obj.grasp_points)} grasp points x "
          f"{CONFIG.views * CONFIG.angles * len(CONFIG.depths)} candidates, mug_001:")
    print(f"    kgdata 1 process  {ours_rate:12,.0f} candidates/s")
    print(f"    kgdata 2 processes{two_rate:12,.0f} candidates/s   (goal >= 200,000)")
    print(f"    dexnet-style      {base_rate:12,.0f} candidates/s   "
          f"ratio x{ours_rate / base_rate:.1f} (1 process each)")


def bench_collisions() -> None:
    rng = np.random.default_rng(0)
    geometry = gripper_geometry(GRIPPER)
    mug = trimesh.creation.annulus(0.03, 0.04, 0.09)
    box = trimesh.creation.box((0.05, 0.08, 0.06))
    poses = [np.eye(4), np.eye(4)]
    poses[1][:3, 3] = [0.11, 0.0, 0.0]
    collider = SceneCollider(geometry, list(zip((mug, box), poses, strict=True)))
    n = 20_000
    anchors = rng.normal(0, 0.05, (n, 3)) + [0.05, 0, 0]
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q[np.linalg.det(q) < 0, :, 2] *= -1
    widths = rng.integers(10, 101, n) / 1000.0
    collider.collide(q[:200], anchors[:200], widths[:200])  # build the cached gripper BVHs
    collider.checks = 0
    clock = time.perf_counter()
    ours = collider.collide(q, anchors, widths)
    seconds = time.perf_counter() - clock
    ours_rate = collider.checks / seconds
    manager = trimesh.collision.CollisionManager()
    for i, (mesh, pose) in enumerate(zip((mug, box), poses, strict=True)):
        manager.add_object(f"o{i}", mesh, pose)
    m = 300
    clock = time.perf_counter()
    theirs = []
    for c in range(m):
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = q[c], anchors[c]
        theirs.append(manager.in_collision_single(geometry.surface(widths[c]), transform))
    base_rate = m / (time.perf_counter() - clock)
    agree = (np.asarray(theirs) == ours[:m]).mean()
    print(f"(b) scene collision, {n} candidates, {collider.checks} narrow-phase checks "
          f"({seconds:.2f} s):")
    print(f"    kgdata FCL cached  {ours_rate:10,.0f} checks/s   ({n / seconds:,.0f} "
          "candidates/s incl. broad phase; goal >= 50,000 checks/s per core)")
    print(f"    trimesh manager    {base_rate:10,.0f} checks/s   ratio x{ours_rate / base_rate:.1f}"
          f", agreement {agree:.3f}")


def bench_frame(models: Path, root: Path) -> None:
    names = ["mug/mug_001", "can/can_000", "bottle/bottle_001", "bowl/bowl_000",
             "camera/camera_000"]
    config = GraspObjectsConfig(voxel_size=0.015)
    subset = root / "frame_models"
    for name in names:
        (subset / name).parent.mkdir(parents=True, exist_ok=True)
        (subset / name).symlink_to(models / name)
    clock = time.perf_counter()
    labels = grasp_objects(subset, root / "frame_labels", config, workers=2)
    label_seconds = time.perf_counter() - clock
    spots = [(-0.12, -0.05), (0.0, -0.06), (0.12, -0.04), (-0.07, 0.07), (0.08, 0.07)]
    write_scene(root / "scenes", [(subset / n, on_table(subset / n, x, y))
                                  for n, (x, y) in zip(names, spots, strict=True)])
    clock = time.perf_counter()
    report = grasp_scenes(root / "scenes", root / "frame_labels", root / "scene_out",
                          GraspScenesConfig(), workers=1)
    seconds = time.perf_counter() - clock
    frame = report["frames"]["00000/0000"]
    print(f"(c) 5-object frame (GraspNet grid, voxel 0.015: {labels['candidates']:,} object "
          f"candidates labelled in {label_seconds:.1f} s on 2 processes):")
    print(f"    grasp scenes {seconds:.1f} s for the frame (goal < 60 s): "
          f"{frame['candidates']:,} candidates checked, {frame['checks']:,} FCL checks")


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        normalize_dataset(REPO / "samples" / "meshes", root / "models",
                          NormalizeConfig(orient="none", points=512), workers=2)
        bench_objects(root / "models")
        bench_collisions()
        bench_frame(root / "models", root)


if __name__ == "__main__":
    main()

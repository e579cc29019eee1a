"""``grasp scenes`` per 5-object frame at the default label density and the full grid: the
exact path against the fast one, same frames, same labels, one run, on cluttered and on sparse
frames; and a new worker's first frame against its later ones.

Five procedural objects (bottle, bowl, can, two mugs) labelled once at the default density and
GraspNet's full grid (300 views x 12 angles x 4 depths; cached in ``--cache``), several frames,
one process (1 core), placed on a table

- **cluttered**: touching, in a ring (0.075 m radius);
- **sparse**: apart, in a ring of 0.2 m radius (no two bounding spheres meet), as most
  CAMERA-style frames are.

On each kind the exact and fast passes alternate ``--repeats`` times and their medians are
compared (the machine is shared: a fast pass is a few seconds, and a change of load during it
had moved one run's ratio by a third); each pass's ratio is printed too.

- **Baseline, python-fcl** (written here, no kgdata code in the loop; cluttered frames): what a
  practitioner writes instead: per labelled instance a ``DynamicAABBTreeCollisionManager``
  holding the other objects' BVHs (built once per frame) and the table as an ``fcl.Halfspace``
  (apart: a half-space's infinite box crashes the AABB tree), one gripper BVH per opening and
  depth (1 mm / 0.1 mm steps, built once), then ``fcl.collide`` with the table and
  ``manager.collide`` per candidate (the standard calls). Run on a random sample of each
  frame's candidates (``--sample``), scaled to the frame; its flags are compared with kgdata's.
  Timed: the collision calls alone, everything it builds once kept out of the clock (and out
  of the scaling), so the baseline is charged less than kgdata, whose figures are its whole
  stage (reading labels, writing the grids): a ratio against it is a lower bound.
- **Baseline, kgdata exact** (``collision = "exact"``, the issue's reference): the same FCL
  models, a bounding-sphere broad phase, then ``fcl.collide`` for every (pose, obstacle) pair
  left; the table as an exact half-space test of the gripper's hull.
- **kgdata** (``collision = "fast"``, the default): one bound per (point, view) for the
  candidates whose swept gripper clears an obstacle or the table (or, over every angle of
  the view, reaches below the table), per rotation bounds over every opening and depth for
  the table, distance-field certificates and exact triangle tests for the rest, in compiled
  loops (``kgdata/grasp/scene_collision.py``); and with ``collision_scope = "observed"`` only
  the candidates whose graspness reaches an observed point.

All read the same per-model candidate tables (built once per model, timed apart and reported);
the flags and graspness are compared. **First frame**: a new process (a worker started on a
cluster, the model cache already in the output folder, the kernels in numba's cache) labels
the cluttered frames; its first frame's seconds against the median of the others, and the
stage report's compile time. Also printed: the peak memory of the process (a grasp-scenes
worker), the camera25 recipe's graspness cost from the measured rate, and the machine's load
average at the start and the end (the figures are only comparable at like loads).

Run: ``.venv/bin/python bench/grasp_scenes.py [--frames 3] [--sample 20000] [--repeats 3]
[--cache DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kgdata.batch.executors import LocalExecutor  # noqa: E402
from kgdata.config import GraspObjectsConfig, GraspScenesConfig  # noqa: E402
from kgdata.grasp.candidates import grasp_rotations  # noqa: E402
from kgdata.grasp.gripper import gripper_from_dict, gripper_geometry  # noqa: E402
from kgdata.grasp.model_cache import ModelCache  # noqa: E402
from kgdata.grasp.scenes import load_instances  # noqa: E402
from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes  # noqa: E402
from kgdata.io import nocs  # noqa: E402
from kgdata.io.grasps import read_graspness, read_label_grid  # noqa: E402
from kgdata.shapes.procedural import generate_instance  # noqa: E402
from tests.grasp_fixtures import make_model, on_table, write_scene  # noqa: E402

OBJECTS = (("bottle", 0.2), ("bowl", 0.2), ("can", 0.15), ("mug", 0.14), ("mug", 0.13))
#: camera25 recipe: 300,000 frames of up to 5 objects.
CAMERA25_FRAMES = 300_000


def labelled_models(cache: Path) -> list[Path]:
    """Models and their full-grid labels, made once into ``cache``."""
    models = cache / "models"
    folders = []
    for k, (category, diagonal) in enumerate(OBJECTS):
        folder = models / category / f"bench_{k}"
        if not (folder / "meta.json").is_file():
            mesh = generate_instance(category, np.random.default_rng(k))
            mesh.apply_scale(diagonal / np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
            make_model(models, category, f"bench_{k}", mesh)
        folders.append(folder)
    report = run_grasp_objects(GraspObjectsConfig(), models, cache / "labels", LocalExecutor(2))
    assert not report["failed"], report["failed"]
    return folders


def ring_frames(root: Path, folders: list[Path], count: int, radius: float) -> Path:
    """``count`` frames of the objects in a ring of ``radius`` (m) on the table, jittered."""
    rng = np.random.default_rng(0)
    for frame in range(count):
        placements = []
        for k, folder in enumerate(folders):
            angle = 2 * np.pi * k / len(folders) + rng.uniform(-0.2, 0.2) * 0.075 / radius
            distance = radius + rng.uniform(-0.01, 0.01)
            placements.append((folder, on_table(folder, distance * np.cos(angle),
                                                distance * np.sin(angle), rng.uniform(0, 6.28))))
        write_scene(root, placements, scene=0, frame=frame)
    return root


def cluttered_frames(root: Path, folders: list[Path], count: int) -> Path:
    """Frames of touching neighbours."""
    return ring_frames(root, folders, count, 0.075)


def timed(scenes: Path, labels: Path, out: Path, frames: int, **options) -> tuple[float, dict]:
    """Seconds per frame of one pass (frame outputs cleared first; the model cache kept)."""
    for scene in out.glob("0*"):
        shutil.rmtree(scene)
    clock = time.perf_counter()
    report = run_grasp_scenes(GraspScenesConfig(figure=False, **options), scenes, labels, out,
                              LocalExecutor(1))
    assert not report["failed"], report["failed"]
    return (time.perf_counter() - clock) / frames, report


def fcl_baseline(scenes: Path, labels: Path, out: Path, frames: int, sample: int,
                 rng: np.random.Generator) -> tuple[float, float]:
    """(seconds per frame, share of sampled flags equal to kgdata's grids in ``out``) of the
    practitioner's python-fcl loop (the module docstring) on ``sample`` candidates a frame."""
    import fcl

    def bvh(mesh: trimesh.Trimesh) -> fcl.BVHModel:
        model = fcl.BVHModel()
        model.beginModel(len(mesh.vertices), len(mesh.faces))
        model.addSubModel(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))
        model.endModel()
        return model

    grippers: dict = {}
    seconds = tested = same = 0
    cache = ModelCache(out / "cache")
    for frame in range(frames):
        label_file = scenes / "00000" / f"{frame:04d}_label.json"
        instances = load_instances(label_file, labels)
        camera = nocs.read_scene_camera(scenes / "00000")
        normal = np.asarray(camera["plane"]["normal"], float)
        labelled = [item for item in instances if item.labels is not None]
        with np.load(out / "00000" / f"{frame:04d}_collision.npz") as data:
            grids = [data[f"arr_{k}"].reshape(-1) for k in range(len(labelled))]
        models = {id(o): bvh(o.mesh) for o in instances}  # each obstacle's BVH, once a frame
        for k, item in enumerate(labelled):
            table = cache.get(item.key, lambda item=item: item.nocs_mesh, item.labels,
                              item.record["input_hash"], item.model_hash)[0]
            geometry = gripper_geometry(gripper_from_dict(item.record["gripper"]))
            grid = read_label_grid(item.labels)
            turn = item.pose[:3, :3]
            rotations = turn @ grasp_rotations(grid.views, grid.angles).reshape(-1, 3, 3)
            points = (table.points * item.label_scale) @ turn.T + item.pose[:3, 3]
            rows = np.sort(rng.choice(len(table.point), min(sample, len(table.point)),
                                      replace=False))
            if not len(rows):
                continue
            # built before the clock, as a practitioner builds them once: the obstacles (the
            # manager does not own its objects: they are kept alive here), the table, and the
            # gripper at each opening and depth the sampled candidates need
            obstacles = [fcl.CollisionObject(models[id(o)],
                                             fcl.Transform(o.pose[:3, :3], o.pose[:3, 3]))
                         for o in instances if o is not item]
            manager = fcl.DynamicAABBTreeCollisionManager()
            manager.registerObjects(obstacles)
            manager.setup()
            table_plane = fcl.CollisionObject(
                fcl.Halfspace(normal, -float(camera["plane"]["offset"])), fcl.Transform())
            request = fcl.CollisionRequest()
            hands = [(int(np.ceil(table.width[row] / 1e-3 - 1e-6)),
                      int(np.rint(grid.depths[table.depth[row]] * 1e4))) for row in rows]
            for width, depth in set(hands) - set(grippers):
                mesh = geometry.surface(min(width * 1e-3, geometry.max_width + 1e-3),
                                        depth * 1e-4)
                grippers[width, depth] = fcl.CollisionObject(bvh(mesh), fcl.Transform())
            hits = np.zeros(len(rows), bool)
            clock = time.perf_counter()
            for n, (row, hand) in enumerate(zip(rows, hands, strict=True)):
                gripper = grippers[hand]
                gripper.setTransform(fcl.Transform(rotations[table.rotation[row]],
                                                   points[table.point[row]]))
                if fcl.collide(gripper, table_plane, request, fcl.CollisionResult()):
                    hits[n] = True
                    continue
                result = fcl.CollisionData(request=request)
                manager.collide(gripper, result, fcl.defaultCollisionCallback)
                hits[n] = result.result.is_collision
            seconds += (time.perf_counter() - clock) * len(table.point) / len(rows)
            tested += len(rows)
            same += int((hits == grids[k][table.flat_index[rows]]).sum())
    return seconds / frames, same / tested


def outputs(out: Path, frames: int) -> list[tuple[dict, dict]]:
    result = []
    for frame in range(frames):
        with np.load(out / "00000" / f"{frame:04d}_collision.npz") as grids:
            result.append((read_graspness(out / "00000" / f"{frame:04d}_graspness.npz"),
                           {k: grids[k] for k in grids.files}))
    return result


def worker_frames(scenes: Path, labels: Path, out: Path) -> dict:
    """A new process labels the frames (fast path, 1 core): its report's per-frame seconds and
    compile time."""
    for scene in out.glob("0*"):
        shutil.rmtree(scene)
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); "
            "from kgdata.batch.executors import LocalExecutor; "
            "from kgdata.config import GraspScenesConfig; "
            "from kgdata.grasp.stage import run_grasp_scenes; "
            "r = run_grasp_scenes(GraspScenesConfig(figure=False), *sys.argv[2:5], "
            "LocalExecutor(1)); "
            "print(json.dumps({'frames': [f['seconds'] for f in r['frames'].values()], "
            "'compile': r['compile_seconds']}))")
    done = subprocess.run([sys.executable, "-c", code, str(REPO), str(scenes), str(labels),
                           str(out)], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def alternated(scenes: Path, labels: Path, out: Path, frames: int, repeats: int) -> tuple:
    """Exact and fast passes over the same frames, alternated ``repeats`` times (a change of
    the shared machine's load falls on both alike): (exact seconds per frame of each pass,
    fast ditto, the last exact pass's report and outputs, the last fast pass's report and
    outputs; one set of outputs of each held, as with one pass)."""
    exact_runs, fast_runs = [], []
    for k in range(repeats):
        seconds, exact_report = timed(scenes, labels, out, frames, collision="exact")
        exact_runs.append(seconds)
        if k == repeats - 1:
            exact = outputs(out, frames)
        seconds, fast_report = timed(scenes, labels, out, frames)
        fast_runs.append(seconds)
    return exact_runs, fast_runs, exact_report, exact, fast_report, outputs(out, frames)


def passes(exact_runs: list[float], fast_runs: list[float]) -> str:
    """How the medians were taken, and each pass's ratio."""
    return (f"(medians of {len(exact_runs)} alternated passes; per pass "
            + ", ".join(f"{e / f:.1f}x" for e, f in zip(exact_runs, fast_runs, strict=True))
            + ")")


def compared(exact: list, fast: list) -> tuple[int, int, float]:
    """(grid cells, cells equal, largest graspness gap) of two passes' outputs."""
    cells = same = 0
    for (_, e_c), (_, f_c) in zip(exact, fast, strict=True):
        for key in e_c:
            cells += e_c[key].size
            same += int((e_c[key] == f_c[key]).sum())
    gap = max(float(np.abs(e[0]["graspness"] - f[0]["graspness"]).max())
              for e, f in zip(exact, fast, strict=True))
    return cells, same, gap


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--sample", type=int, default=20_000,
                        help="candidates per instance and frame for the python-fcl baseline")
    parser.add_argument("--repeats", type=int, default=3, choices=range(1, 100), metavar="N",
                        help="alternated exact and fast passes over each kind of frame (medians)")
    parser.add_argument("--cache", type=Path,
                        default=Path(tempfile.gettempdir()) / "kgdata-bench-grasp-scenes")
    args = parser.parse_args()
    load_start = os.getloadavg()
    clock = time.perf_counter()
    folders = labelled_models(args.cache)
    labels = args.cache / "labels"
    print(f"labels ready ({time.perf_counter() - clock:.0f} s)")
    with tempfile.TemporaryDirectory() as tmp:
        scenes = cluttered_frames(Path(tmp) / "scenes", folders, args.frames)
        sparse = ring_frames(Path(tmp) / "sparse", folders, args.frames, 0.2)
        out = Path(tmp) / "out"
        clock = time.perf_counter()
        run_grasp_scenes(GraspScenesConfig(figure=False), scenes, labels, out,
                         LocalExecutor(1))  # tables and fields once per model; compiles
        first = time.perf_counter() - clock
        worker = worker_frames(scenes, labels, out)
        exact_runs, fast_runs, exact_report, exact, fast_report, fast = alternated(
            scenes, labels, out, args.frames, args.repeats)
        fcl_s, fcl_same = fcl_baseline(scenes, labels, out, args.frames, args.sample,
                                       np.random.default_rng(0))
        seen_s, _ = timed(scenes, labels, out, args.frames, collision_scope="observed")
        seen = outputs(out, args.frames)
        sparse_exact_runs, sparse_fast_runs, sparse_report, sparse_exact, _, sparse_fast = \
            alternated(sparse, labels, out, args.frames, args.repeats)
    exact_s, fast_s = statistics.median(exact_runs), statistics.median(fast_runs)
    sparse_exact_s = statistics.median(sparse_exact_runs)
    sparse_fast_s = statistics.median(sparse_fast_runs)
    cells, same, graspness_gap = compared(exact, fast)
    _, _, seen_gap = compared(exact, seen)
    sparse_cells, sparse_same, sparse_gap = compared(sparse_exact, sparse_fast)
    frames = list(exact_report["frames"].values())
    candidates = sum(f["candidates"] for f in frames) / args.frames
    checks = sum(f["checks"] for f in frames) / args.frames
    fast_checks = sum(f["checks"] for f in fast_report["frames"].values()) / args.frames
    sparse_checks = sum(f["checks"] for f in sparse_report["frames"].values()) / args.frames
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"5-object frames, default density, full grid, 1 core, {args.frames} frames of each "
          f"kind, {candidates:,.0f} candidates per frame")
    print(f"  first pass (tables, fields, compile; once per model): {first:.1f} s")
    print("cluttered (touching):")
    print(f"  baseline, python-fcl manager:  {fcl_s:6.2f} s/frame (collision calls only, from "
          f"{args.sample:,} candidates per instance; flags equal to kgdata's on {fcl_same:.4%})")
    print(f"  baseline, kgdata exact FCL:    {exact_s:6.2f} s/frame ({checks:,.0f} FCL checks)")
    print(f"  kgdata, fast:                  {fast_s:6.2f} s/frame ({fast_checks:,.0f} FCL "
          f"checks)  {exact_s / fast_s:5.1f}x exact {passes(exact_runs, fast_runs)}, "
          f"{fcl_s / fast_s:5.1f}x python-fcl")
    print(f"  kgdata, fast, observed scope:  {seen_s:6.2f} s/frame  {exact_s / seen_s:5.1f}x "
          f"exact, {fcl_s / seen_s:5.1f}x python-fcl")
    print(f"  flags equal on {same / cells:.6%} of {cells:,} grid cells; graspness gap "
          f"{graspness_gap:.4f} (fast), {seen_gap:.4f} (observed scope)")
    print("sparse (apart):")
    print(f"  baseline, kgdata exact FCL:    {sparse_exact_s:6.2f} s/frame ({sparse_checks:,.0f} "
          "FCL checks)")
    print(f"  kgdata, fast:                  {sparse_fast_s:6.2f} s/frame  "
          f"{sparse_exact_s / sparse_fast_s:5.1f}x exact "
          f"{passes(sparse_exact_runs, sparse_fast_runs)}")
    print(f"  flags equal on {sparse_same / sparse_cells:.6%} of {sparse_cells:,} grid cells; "
          f"graspness gap {sparse_gap:.4f}")
    later = statistics.median(worker["frames"][1:]) if len(worker["frames"]) > 1 else None
    print(f"new worker process, cluttered frames: first frame {worker['frames'][0]:.2f} s, "
          + (f"median of the others {later:.2f} s ({worker['frames'][0] / later:.2f}x), "
             if later else "")
          + f"compile time in its report {worker['compile']:.2f} s")
    print(f"  peak memory of this worker: {peak:,.0f} MiB")
    for name, seconds in (("exact", exact_s), ("fast", fast_s), ("fast, observed", seen_s)):
        hours = CAMERA25_FRAMES * seconds / 3600
        print(f"  camera25 graspness (cluttered frames), {name}: {hours:,.0f} core-hours "
              f"({hours / 64:.1f} h on 64 cores)")
    print("load average (1, 5, 15 min): at the start "
          + ", ".join(f"{v:.2f}" for v in load_start) + "; at the end "
          + ", ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()

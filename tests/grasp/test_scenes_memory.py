"""Peak memory of a grasp-scenes worker on full-grid labels (300 views x 12 angles x 4 depths)
of five 3,000-point objects, measured in fresh processes against the bounds documented in
``kgdata/grasp/scenes.py``: the first process on a machine compiles the collision kernels
(numba caches them), :data:`~kgdata.grasp.scenes.COLD_WORKER_MEMORY_BOUND_MIB`; every later
one, :data:`~kgdata.grasp.scenes.WORKER_MEMORY_BOUND_MIB`."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import trimesh

from kgdata.grasp.candidates import fibonacci_views, inplane_angles
from kgdata.grasp.force_closure import FRICTION_LEVELS
from kgdata.grasp.gripper import PRESETS
from kgdata.grasp.scenes import COLD_WORKER_MEMORY_BOUND_MIB, WORKER_MEMORY_BOUND_MIB
from kgdata.io.grasps import LABEL_FORMAT, LabelGrid, write_grasp_labels, write_label_part
from kgdata.shapes.procedural import generate_instance
from tests.grasp_fixtures import make_model, on_table, write_scene

POINTS, VIEWS, ANGLES, DEPTHS = 3000, 300, 12, (0.01, 0.02, 0.03, 0.04)


def full_grid_labels(path, mesh: trimesh.Trimesh, diagonal: float, model: str,
                     rng: np.random.Generator) -> None:
    """A label file of the full grid at 3,000 surface points, 3 % of candidates testable
    (about what the object stage finds), streamed block by block."""
    points = trimesh.sample.sample_surface(mesh, POINTS, seed=int(rng.integers(1 << 31)))[0]
    shape = (VIEWS, ANGLES, len(DEPTHS))

    def block(count):
        scores = np.where(rng.random((count, *shape)) < 0.03,
                          rng.choice(FRICTION_LEVELS, (count, *shape)), -1.0)
        offsets = np.zeros((count, *shape, 3), np.float32)
        offsets[..., 0] = inplane_angles(ANGLES)[None, None, :, None]
        offsets[..., 1] = np.asarray(DEPTHS)
        offsets[..., 2] = np.where(scores > 0, rng.uniform(0.01, 0.08, scores.shape), 0.0)
        return {"offsets": offsets, "collision": scores <= 0,
                "scores": scores.astype(np.float32)}

    parts = []  # block files, as the object stage writes them: one block in memory at a time
    for start in range(0, POINTS, 500):
        parts.append(path.parent / f"{path.stem}.part{start}.npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        write_label_part(parts[-1], **block(min(500, POINTS - start)))
    gripper = PRESETS["graspnet"].model_dump(mode="json")
    grid = LabelGrid(fibonacci_views(VIEWS), inplane_angles(ANGLES), np.asarray(DEPTHS),
                     np.asarray(FRICTION_LEVELS), gripper)
    write_grasp_labels(path, points, parts, grid)
    for part in parts:
        part.unlink()
    path.with_suffix(".json").write_text(json.dumps({
        "format": LABEL_FORMAT, "model": model, "metric_diagonal": diagonal,
        "gripper": gripper, "grid": {"views": VIEWS, "angles": ANGLES, "depths": list(DEPTHS),
                                     "friction_levels": list(FRICTION_LEVELS)},
        "counts": {"points": POINTS, "candidates": POINTS * int(np.prod(shape)),
                   "collision_free": 0, "per_mu": {}},
        "warnings": [], "input_hash": f"synthetic-{model}"}))


def test_worker_memory_on_full_grid_labels_of_five_objects(tmp_path):
    rng = np.random.default_rng(0)
    folders = []
    for k, (category, diagonal) in enumerate((("bottle", 0.2), ("bowl", 0.2), ("can", 0.15),
                                              ("mug", 0.14), ("mug", 0.13))):
        mesh = generate_instance(category, rng)
        mesh.apply_scale(diagonal / np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
        folder = make_model(tmp_path / "models", category, f"m{k}", mesh)
        full_grid_labels(tmp_path / "labels" / category / f"m{k}.npz", mesh, diagonal,
                         f"../../models/{category}/m{k}", rng)
        folders.append(folder)
    placements = [(f, on_table(f, 0.075 * np.cos(2 * np.pi * k / 5),
                               0.075 * np.sin(2 * np.pi * k / 5))) for k, f in enumerate(folders)]
    write_scene(tmp_path / "scenes", placements, scene=0)
    script = (
        "import re, sys\n"
        "from pathlib import Path\n"
        "from kgdata.config import GraspScenesConfig\n"
        "from kgdata.grasp.stage import run_grasp_scenes\n"
        "root = Path(sys.argv[1])\n"
        "report = run_grasp_scenes(GraspScenesConfig(figure=False), root / 'scenes',\n"
        "                          root / 'labels', root / sys.argv[2])\n"
        "assert not report['failed'], report['failed']\n"
        "print(report['frames']['00000/0000']['candidates'])\n"
        # the high-water mark of this address space (ru_maxrss would carry pytest's from the
        # fork)
        "status = Path('/proc/self/status').read_text()\n"
        "print(int(re.search(r'VmHWM:\\s+(\\d+) kB', status).group(1)) // 1024)\n")
    peaks = []
    for out in ("first", "second"):  # the second finds the kernels compiled
        done = subprocess.run([sys.executable, "-c", script, str(tmp_path), out],
                              capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr[-3000:]
        candidates, peak_mib = (int(v) for v in done.stdout.split()[-2:])
        assert candidates > 5 * POINTS * VIEWS * ANGLES * len(DEPTHS) * 0.02
        peaks.append(peak_mib)
    assert peaks[0] < COLD_WORKER_MEMORY_BOUND_MIB, f"first worker: peak {peaks[0]} MiB"
    assert peaks[1] < WORKER_MEMORY_BOUND_MIB, f"peak {peaks[1]} MiB"
    print(f"grasp-scenes worker peak: {peaks[1]} MiB ({peaks[0]} MiB compiling) for "
          f"{candidates:,} candidates")

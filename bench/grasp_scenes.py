"""``grasp scenes`` per 5-object frame at the default label density: where the time goes.

Five procedural objects (bottle, bowl, can, two mugs) labelled once at the default density and
GraspNet's full grid (300 views x 12 angles x 4 depths, grasp points every 5 mm; cached in
``--cache``), placed touching in a ring on a table, several frames, one process. Prints seconds
per frame, candidates and FCL checks per frame, the share of the FCL loop, and the camera25
recipe's cost from the measured rate. (Issue 14's fast path is not built yet: this is its
baseline. A distance-grid prune before FCL was tried and removed: in this clutter 62 % of the
candidates are within 2.6 cm of another object, and the prune cost what it saved, 0.9x.)

Run: ``.venv/bin/python bench/grasp_scenes.py [--frames 3] [--cache DIR]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kgdata.config import GraspObjectsConfig, GraspScenesConfig  # noqa: E402
from kgdata.grasp.objects import grasp_objects  # noqa: E402
from kgdata.grasp.scenes import grasp_scenes  # noqa: E402
from kgdata.synth.shapes import generate_instance  # noqa: E402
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
    report = grasp_objects(models, cache / "labels", GraspObjectsConfig(), workers=2)
    assert not report["failed"], report["failed"]
    return folders


def cluttered_frames(root: Path, folders: list[Path], count: int) -> Path:
    rng = np.random.default_rng(0)
    for frame in range(count):
        placements = []
        for k, folder in enumerate(folders):  # a ring of touching neighbours
            angle = 2 * np.pi * k / len(folders) + rng.uniform(-0.2, 0.2)
            radius = 0.075 + rng.uniform(-0.01, 0.01)
            placements.append((folder, on_table(folder, radius * np.cos(angle),
                                                radius * np.sin(angle), rng.uniform(0, 6.28))))
        write_scene(root, placements, scene=0, frame=frame)
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--cache", type=Path,
                        default=Path(tempfile.gettempdir()) / "kgdata-bench-grasp-scenes")
    args = parser.parse_args()
    clock = time.perf_counter()
    folders = labelled_models(args.cache)
    print(f"labels ready ({time.perf_counter() - clock:.0f} s)")
    with tempfile.TemporaryDirectory() as tmp:
        scenes = cluttered_frames(Path(tmp) / "scenes", folders, args.frames)
        clock = time.perf_counter()
        report = grasp_scenes(scenes, args.cache / "labels", Path(tmp) / "out",
                              GraspScenesConfig(figure=False), workers=1)
        seconds = (time.perf_counter() - clock) / args.frames
        assert not report["failed"], report["failed"]
    frames = report["frames"].values()
    candidates = sum(f["candidates"] for f in frames) / args.frames
    checks = sum(f["checks"] for f in frames) / args.frames
    print(f"5-object frame, default density, full grid, 1 core ({args.frames} frames): "
          f"{seconds:.2f} s/frame, {candidates:,.0f} candidates tested, {checks:,.0f} FCL "
          f"checks ({checks / seconds:,.0f}/s)")
    hours = CAMERA25_FRAMES * seconds / 3600
    print(f"camera25 graspness at this rate: {hours:,.0f} core-hours "
          f"({hours / 64:.1f} h on 64 cores; issue 14's goal: <= 100 core-hours)")


if __name__ == "__main__":
    main()

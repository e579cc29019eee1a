"""Scale, measured: the camera25 recipe's per-frame stages on >= 2,000 frames on a real local Dask
cluster (a ``dask scheduler`` process and ``dask worker`` processes), frames/s per worker for
each stage, the workers' peak memory, and the camera25 cost from those rates.

The models are ``bench/grasp_scenes.py``'s five procedural objects, labelled on the camera25
grid (300 views x 12 angles x 4 depths at the default point spacing) once into its cache; the
scenes use the samples' background with the camera25 recipe's render settings (5 objects,
Kinect-like depth noise; no distractors: the five are the only models) and its grasp-scenes
settings (the observed scope). There is no baseline to compare with here: the figures are the
rates themselves, in one run, and the estimate printed is the one ``recipes/camera25.toml``
quotes.

Run: ``.venv/bin/python bench/scale.py [--frames 2000] [--workers 2] [--cache DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from grasp_scenes import labelled_models  # noqa: E402

from kgdata.categories import category  # noqa: E402
from kgdata.config import GraspScenesConfig, RenderConfig  # noqa: E402
from kgdata.grasp.stage import run_grasp_scenes  # noqa: E402
from kgdata.pipeline.executors import DaskExecutor  # noqa: E402
from kgdata.render.stage import run_render  # noqa: E402

CAMERA25 = tomllib.loads((REPO / "recipes" / "camera25.toml").read_text("utf-8"))
CAMERA25_FRAMES = CAMERA25["render"]["frames"]
CAMERA25_MODELS = 1_000


def peak_memory_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def labelled_copy(models: Path, folder: Path) -> Path:
    """The models with their NOCS class ids in ``meta.json`` (the bench writes class 0)."""
    shutil.copytree(models, folder)
    for meta_path in folder.glob("*/*/meta.json"):
        meta = json.loads(meta_path.read_text())
        meta["class_id"] = category(meta["category"]).id
        meta_path.write_text(json.dumps(meta))
    return folder


def start_cluster(folder: Path, workers: int) -> tuple[list[subprocess.Popen], str]:
    """A scheduler process and ``workers`` single-threaded worker processes."""
    dask = str(Path(sys.executable).with_name("dask"))
    file = folder / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    processes = [subprocess.Popen([dask, "scheduler", "--scheduler-file", str(file),
                                   "--no-dashboard", "--port", "0"], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    for _ in range(200):
        if file.is_file():
            break
        time.sleep(0.1)
    processes.append(subprocess.Popen([dask, "worker", "--scheduler-file", str(file),
                                       "--nworkers", str(workers), "--nthreads", "1",
                                       "--no-dashboard", "--memory-limit", "4GiB"], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    return processes, json.loads(file.read_text())["address"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cache", type=Path,
                        default=Path(tempfile.gettempdir()) / "kgdata-bench-grasp-scenes")
    args = parser.parse_args()
    clock = time.perf_counter()
    labelled_models(args.cache)
    print(f"models and labels ready ({time.perf_counter() - clock:.0f} s)")
    tmp = Path(tempfile.mkdtemp(prefix="kgdata-scale-"))
    processes, address = start_cluster(tmp, args.workers)
    rates = {}
    try:
        with DaskExecutor(address) as executor:
            while executor.workers < args.workers:
                time.sleep(0.2)
            models = labelled_copy(args.cache / "models", tmp / "models")
            render = RenderConfig(**{**CAMERA25["render"], "frames": args.frames,
                                     "distractors": 0,
                                     "models": [models],
                                     "backgrounds": [REPO / "samples" / "backgrounds" /
                                                     "table_000"]})
            clock = time.perf_counter()
            report = run_render(render, tmp / "render", executor)
            seconds = time.perf_counter() - clock
            assert not report["failed"], report["failed"][:3]
            rates["render"] = report["frames_written"] / seconds / args.workers

            scenes = GraspScenesConfig(**CAMERA25["grasp_scenes"], figure=False)
            clock = time.perf_counter()
            report = run_grasp_scenes(scenes, tmp / "render", args.cache / "labels",
                                      tmp / "graspness", executor)
            seconds = time.perf_counter() - clock
            assert not report["failed"], report["failed"][:3]
            labelled = report["counts"]["done"]
            rates["grasp_scenes"] = labelled / seconds / args.workers
            peaks = executor.client.run(peak_memory_mib)
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            process.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{args.frames:,} frames on a local Dask cluster of {args.workers} single-threaded "
          f"workers (scheduler in its own process)")
    print(f"  render        {rates['render']:6.2f} frames/s per worker")
    print(f"  grasp scenes  {rates['grasp_scenes']:6.2f} frames/s per worker "
          f"({labelled:,} frames, collision {scenes.collision}, scope "
          f"{scenes.collision_scope})")
    print(f"  peak memory per worker: {max(peaks.values()):,.0f} MiB (all: "
          f"{', '.join(f'{v:,.0f}' for v in peaks.values())})")
    hours = {"render": CAMERA25_FRAMES / rates["render"] / 3600,
             "grasp_scenes": CAMERA25_FRAMES / rates["grasp_scenes"] / 3600}
    print(f"camera25 ({CAMERA25_FRAMES:,} frames): render {hours['render']:,.0f} core-h, "
          f"grasp scenes {hours['grasp_scenes']:,.0f} core-h, together "
          f"{sum(hours.values()):,.0f} core-h ({sum(hours.values()) / 64:.1f} h on 64 cores), "
          f"plus grasp objects for {CAMERA25_MODELS:,} models (bench/grasp.py)")


if __name__ == "__main__":
    main()

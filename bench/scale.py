"""Scale, measured: the camera25 recipe's per-frame stages on >= 2,000 frames on a real local Dask
cluster (a ``dask scheduler`` process and ``dask worker`` processes), frames/s per worker for
each stage, the workers' peak memory, and the camera25 cost from those rates.

The models are ``bench/grasp_scenes.py``'s five procedural objects, labelled on the camera25
grid (300 views x 12 angles x 4 depths at the default point spacing) once into its cache; the
scenes use the samples' background with the camera25 recipe's render settings (5 objects,
Kinect-like depth noise; no distractors: the five are the only models) and its grasp-scenes
settings (the observed scope). The baseline is what one machine runs without a cluster: the same
stages on local worker processes (``LocalExecutor``), on a subset of the frames; the ratio shows
what the cluster costs per frame. The estimate printed is the one ``recipes/camera25.toml``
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

from kgdata.batch.executors import DaskExecutor, LocalExecutor  # noqa: E402
from kgdata.categories import category  # noqa: E402
from kgdata.config import GraspScenesConfig, RenderConfig  # noqa: E402
from kgdata.grasp.stage import run_grasp_scenes  # noqa: E402
from kgdata.render.stage import run_render  # noqa: E402

CAMERA25 = tomllib.loads((REPO / "recipes" / "camera25.toml").read_text("utf-8"))
CAMERA25_FRAMES = CAMERA25["render"]["frames"]
CAMERA25_MODELS = 1_000


def peak_memory_mib() -> float:
    """This process's peak resident memory (its address space's high-water mark)."""
    import re

    status = Path("/proc/self/status").read_text()
    return int(re.search(r"VmHWM:\s+(\d+) kB", status).group(1)) / 1024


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


def stage_rates(executor, frames: int, workers: int, folder: Path, models: Path,
                labels: Path) -> dict[str, float]:
    """Frames/s per worker of render and grasp scenes on ``frames`` frames in ``folder``."""
    render = RenderConfig(**{**CAMERA25["render"], "frames": frames, "distractors": 0,
                             "models": [models],
                             "backgrounds": [REPO / "samples" / "backgrounds" / "table_000"]})
    clock = time.perf_counter()
    report = run_render(render, folder / "render", executor)
    seconds = time.perf_counter() - clock
    assert not report["failed"], report["failed"][:3]
    rates = {"render": report["frames_written"] / seconds / workers}
    scenes = GraspScenesConfig(**CAMERA25["grasp_scenes"])
    clock = time.perf_counter()
    report = run_grasp_scenes(scenes, folder / "render", labels, folder / "graspness", executor)
    seconds = time.perf_counter() - clock
    assert not report["failed"], report["failed"][:3]
    rates["grasp_scenes"] = report["counts"]["done"] / seconds / workers
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--baseline-frames", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cache", type=Path,
                        default=Path(tempfile.gettempdir()) / "kgdata-bench-grasp-scenes")
    args = parser.parse_args()
    clock = time.perf_counter()
    labelled_models(args.cache)
    print(f"models and labels ready ({time.perf_counter() - clock:.0f} s)")
    tmp = Path(tempfile.mkdtemp(prefix="kgdata-scale-"))
    models = labelled_copy(args.cache / "models", tmp / "models")
    labels = args.cache / "labels"
    # the baseline: the same stages on local worker processes, what one machine runs
    local = stage_rates(LocalExecutor(args.workers), args.baseline_frames, args.workers,
                        tmp / "local", models, labels)
    processes, address = start_cluster(tmp, args.workers)
    try:
        with DaskExecutor(address) as executor:
            while executor.workers < args.workers:
                time.sleep(0.2)
            rates = stage_rates(executor, args.frames, args.workers, tmp / "dask", models,
                                labels)
            peaks = executor.client.run(peak_memory_mib)
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            process.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{args.frames:,} frames on a local Dask cluster of {args.workers} single-threaded "
          f"workers (scheduler in its own process); baseline: {args.baseline_frames:,} frames "
          f"on {args.workers} local worker processes")
    for stage in ("render", "grasp_scenes"):
        print(f"  {stage:13s} baseline {local[stage]:6.2f}, Dask {rates[stage]:6.2f} frames/s "
              f"per worker ({rates[stage] / local[stage]:.2f}x)")
    print(f"  peak memory per Dask worker: {max(peaks.values()):,.0f} MiB (all: "
          f"{', '.join(f'{v:,.0f}' for v in peaks.values())})")
    hours = {stage: CAMERA25_FRAMES / rates[stage] / 3600 for stage in rates}
    print(f"camera25 ({CAMERA25_FRAMES:,} frames) at the Dask rates: render "
          f"{hours['render']:,.0f} core-h, grasp scenes {hours['grasp_scenes']:,.0f} core-h, "
          f"together {sum(hours.values()):,.0f} core-h ({sum(hours.values()) / 64:.1f} h on 64 "
          f"cores), plus grasp objects for {CAMERA25_MODELS:,} models (bench/grasp.py)")


if __name__ == "__main__":
    main()

"""Scale, measured with start-up included: the camera25 recipe's per-frame stages on a real
local Dask cluster (a ``dask scheduler`` process and ``dask worker`` processes under nannies),
its workers restarted half-way through each stage (as a preempted or recycled worker is), frames/s
per worker for each stage with everything in the wall time (the cluster's start, each worker's
imports, kernel loads and first frames, the restart and the frames it loses), the workers'
peak memory, and the camera25 cost from those figures.

The models are ``bench/grasp_scenes.py``'s five procedural objects, labelled on the camera25
grid (300 views x 12 angles x 4 depths at the default point spacing) once into its cache; the
scenes use the samples' background with the camera25 recipe's render settings (5 objects,
Kinect-like depth noise; no distractors: the five are the only models) and its grasp-scenes
settings (the observed scope). The baseline is what one machine runs without a cluster: the same
stages on local worker processes (``LocalExecutor``), on a subset of the frames; the ratio shows
what the cluster costs per frame. The estimate printed is the one ``recipes/camera25.toml``
quotes: the steady per-frame cost (the median frame) times 300,000 frames, plus each worker
start's measured overhead (start-up and the restart's lost time) for a 64-worker cluster whose
workers each start twice.

Run: ``.venv/bin/python bench/scale.py [--frames 120] [--workers 2] [--cache DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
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
#: Workers of the cluster the estimate is for.
CLUSTER_WORKERS = 64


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
                labels: Path, restart=None) -> dict[str, dict[str, float]]:
    """Per stage (render, grasp scenes) on ``frames`` frames in ``folder``: frames/s per worker
    over the stage's wall time, the median frame's seconds, the units' compile seconds and the
    seconds lost to ``restart`` (called once, half-way through each stage's units)."""
    render = RenderConfig(**{**CAMERA25["render"], "frames": frames, "distractors": 0,
                             "models": [models],
                             "backgrounds": [REPO / "samples" / "backgrounds" / "table_000"]})
    scenes = GraspScenesConfig(**CAMERA25["grasp_scenes"])
    stages = {"render": lambda **kw: run_render(render, folder / "render", executor, **kw),
              "grasp_scenes": lambda **kw: run_grasp_scenes(scenes, folder / "render", labels,
                                                            folder / "graspness", executor,
                                                            **kw)}
    rates = {}
    for name, run in stages.items():
        results, lost, total = [], [0.0], [0]

        def on_result(result, results=results, lost=lost, total=total):
            results.append(result)
            if restart is not None and len(results) == total[0] // 2:
                clock = time.perf_counter()
                restart()
                lost[0] = time.perf_counter() - clock

        clock = time.perf_counter()
        report = run(on_start=lambda n, total=total: total.__setitem__(0, n),
                     on_result=on_result)
        seconds = time.perf_counter() - clock
        assert not report["failed"], report["failed"][:3]
        done = report["frames_written"] if name == "render" else report["counts"]["done"]
        per_unit = done / max(1, len(results))
        rates[name] = {"rate": done / seconds / workers, "frames": done, "seconds": seconds,
                       "median": statistics.median(r.seconds for r in results) / per_unit,
                       "first": max(r.seconds for r in results) / per_unit,
                       "compile": sum(r.compile_seconds for r in results),
                       "restart": lost[0]}
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--baseline-frames", type=int, default=40)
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
    clock = time.perf_counter()
    processes, address = start_cluster(tmp, args.workers)
    try:
        with DaskExecutor(address) as executor:
            while executor.workers < args.workers:
                time.sleep(0.2)
            startup = time.perf_counter() - clock

            def restart():
                executor.client.restart_workers(list(executor.client.scheduler_info()
                                                     ["workers"]))
                while executor.workers < args.workers:
                    time.sleep(0.2)

            rates = stage_rates(executor, args.frames, args.workers, tmp / "dask", models,
                                labels, restart)
            peaks = executor.client.run(peak_memory_mib)
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            process.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{args.frames:,} frames on a local Dask cluster of {args.workers} single-threaded "
          f"workers (scheduler in its own process; cluster up in {startup:.1f} s), every worker "
          f"restarted half-way through each stage; baseline: {args.baseline_frames:,} frames on "
          f"{args.workers} local worker processes")
    for stage in ("render", "grasp_scenes"):
        r = rates[stage]
        print(f"  {stage:13s} baseline {local[stage]['rate']:6.2f}, Dask {r['rate']:6.2f} "
              f"frames/s per worker, start-up and restart included "
              f"({r['rate'] / local[stage]['rate']:.2f}x); median frame {r['median']:.3f} s, "
              f"slowest unit {r['first']:.3f} s/frame, compiling {r['compile']:.1f} s, "
              f"restart {r['restart']:.1f} s")
    print(f"  peak memory per Dask worker: {max(peaks.values()):,.0f} MiB (all: "
          f"{', '.join(f'{v:,.0f}' for v in peaks.values())})")
    # extrapolated: the steady per-frame cost, plus every worker start's measured overhead
    # (what the stage's wall time holds beyond its frames' steady cost, per worker start)
    starts = 2  # each worker: its start and one restart, as measured here
    hours, overhead = {}, {}
    for stage, r in rates.items():
        steady = r["frames"] * r["median"]
        overhead[stage] = max(0.0, r["seconds"] * args.workers - steady) / (starts * args.workers)
        hours[stage] = (CAMERA25_FRAMES * r["median"]
                        + CLUSTER_WORKERS * starts * overhead[stage]) / 3600
    # the cluster's first start (processes up, idle); the restarts are in the stages' overhead
    hours["start"] = CLUSTER_WORKERS * startup / 3600
    print(f"  overhead per worker start beyond steady frames: render {overhead['render']:.1f} s, "
          f"grasp scenes {overhead['grasp_scenes']:.1f} s (cluster start {startup:.1f} s)")
    print(f"camera25 ({CAMERA25_FRAMES:,} frames) extrapolated: median frames plus "
          f"{CLUSTER_WORKERS} workers x {starts} starts: render {hours['render']:,.0f} core-h, "
          f"grasp scenes {hours['grasp_scenes']:,.0f} core-h, worker processes starting "
          f"{hours['start']:,.1f} core-h, together "
          f"{sum(hours.values()):,.0f} core-h ({sum(hours.values()) / CLUSTER_WORKERS:.1f} h on "
          f"{CLUSTER_WORKERS} cores), plus grasp objects for {CAMERA25_MODELS:,} models "
          "(bench/grasp.py)")


if __name__ == "__main__":
    main()

"""Benchmark of ``kgdata render``: frames per second at 640x480 with 5 textured objects
(procedural textures on the samples), shadows, anti-aliasing and the sensor look, every file
written, on 1 and 2 workers, with the split between passes, compositing and encoding, against
the baseline a practitioner would write, in the same run: one reused pyrender renderer, a scene
per frame with the same textured materials, pyrender's lit textured PBR colour pass plus its
segmentation pass and a vertex-colour NOCS pass, composited in numpy and written with the same
writer (no shadows on the table, no sensor look); its meshes are built once per model and its
layouts (kgdata's placement, so both draw the same kind of frames) before its clock starts, so
only rendering, compositing and writing are timed. It runs in one process, as such a script does,
where llvmpipe rasterises on every core by itself; each of kgdata's 2 workers rasterises in
its own thread, so both sides have the same 2 cores. The 2-worker rate is given with its
start-up (~2 s: the forkserver importing the stage, then per worker a GL context and the
models) and without it, from a second, shorter run. Last, the CPU time of each of kgdata's
passes, the instance pass beside pyrender's own read-back of it, alternated on the same frames.

    .venv/bin/python bench/render.py [--frames 300] [--baseline-frames 10] [--pass-frames 10]

300 frames by default: with fewer, the workers' start-up (a process, a GL context, the models)
weighs on the rate.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
import pyrender  # noqa: E402
import trimesh  # noqa: E402

from kgdata.batch.executors import LocalExecutor  # noqa: E402
from kgdata.config import NormalizeConfig, RenderConfig  # noqa: E402
from kgdata.io.nocs import NocsFrame, NocsInstance, depth_to_mm, write_frame  # noqa: E402
from kgdata.normalize.stage import run_normalize  # noqa: E402
from kgdata.render.background import (  # noqa: E402
    find_backgrounds,
    find_plane,
    load_background,
    support_region,
)
from kgdata.render.frame import shading_window  # noqa: E402
from kgdata.render.materials import albedo_mesh  # noqa: E402
from kgdata.render.placement import Placer  # noqa: E402
from kgdata.render.pool import model_pool  # noqa: E402
from kgdata.render.renderer import opengl_camera_pose  # noqa: E402
from kgdata.render.scene import scene_object  # noqa: E402
from kgdata.render.stage import run_render  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def baseline(config: RenderConfig, out: Path, frames: int) -> tuple[float, float]:
    """Render ``frames`` frames the straightforward way; returns the wall and CPU seconds of
    its render loop (what it builds once is outside both clocks, while kgdata's figures are
    its whole stage, start-up and placement included: the ratio is a lower bound for
    kgdata). Depth and files go through kgdata's writer (``depth_to_mm``, ``write_frame``) on
    both sides: the same outputs, the same encoding cost."""
    from kgdata.io.models import list_models

    objects, _ = model_pool(list_models(config.models[0]), config)
    source = find_backgrounds(config.backgrounds[0])[0]
    background = load_background(source, config.width, config.height)
    support = support_region(background, find_plane(
        background, config.plane, np.random.default_rng(0)), config.plane)
    k = background.intrinsics
    rng = np.random.default_rng(0)
    # built once, before the clock, as such a script builds them: each model's textured and
    # NOCS-coloured pyrender meshes, and every frame's layout (kgdata's placement, so that both
    # sides draw the same kind of frames)
    models = [scene_object(entry, config, rng, out) for entry in objects]
    textured = [albedo_mesh(o.spec.mesh, o.appearance) for o in models]
    coloured = []
    for obj in models:
        nocs = trimesh.Trimesh(obj.spec.mesh.vertices, obj.spec.mesh.faces, process=False)
        nocs.visual.vertex_colors = np.clip(
            (nocs.vertices / obj.spec.scale + 0.5) * 255, 0, 255).astype(np.uint8)
        coloured.append(pyrender.Mesh.from_trimesh(nocs))
    layouts = []
    for _ in range(frames):
        picks = rng.choice(len(models), config.objects, replace=False)
        placer = Placer([models[i].spec for i in picks], support, k, config.placement_tries)
        poses, _ = placer.place_all(rng, [models[i].entry.model_id for i in picks])
        layouts.append([(int(i), p) for i, p in zip(picks, poses, strict=True) if p is not None])
    renderer = pyrender.OffscreenRenderer(config.width, config.height)
    camera = pyrender.IntrinsicsCamera(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, 0.05, 20.0)
    camera_pose = opengl_camera_pose(np.eye(4))
    start, cpu_start = time.perf_counter(), time.process_time()
    for frame, layout in enumerate(layouts):
        chosen = [models[i] for i, _ in layout]
        poses = [pose for _, pose in layout]
        scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0.3] * 3)
        nocs_scene = pyrender.Scene(bg_color=[0, 0, 0, 0])
        scene.add(camera, pose=camera_pose)
        nocs_scene.add(camera, pose=camera_pose)
        scene.add(pyrender.DirectionalLight(intensity=3.0), pose=camera_pose)
        seg_map = {}
        for index, (i, pose) in enumerate(layout):
            node = scene.add(textured[i], pose=pose)
            seg_map[node] = [index + 1] * 3
            nocs_scene.add(coloured[i], pose=pose)
        color, _ = renderer.render(scene, flags=pyrender.RenderFlags.RGBA)
        ids, depth = renderer.render(scene, flags=pyrender.RenderFlags.SEG,
                                     seg_node_map=seg_map)
        coord, _ = renderer.render(nocs_scene, flags=pyrender.RenderFlags.FLAT)
        ids = ids[..., 0]
        wins = (ids > 0) & ((background.depth <= 0) | (depth < background.depth))
        alpha = color[..., 3:4] / 255.0
        rgb = np.where(wins[..., None], color[..., :3] + (1 - alpha) * background.color,
                       background.color).astype(np.uint8)
        mask = np.where(wins, ids, 255).astype(np.uint8)
        composed = np.where(wins, depth, background.depth)
        instances = [NocsInstance(i + 1, o.entry.class_id, o.entry.category, "0", o.entry.model_id,
                                  pose @ np.diag([o.spec.scale] * 3 + [1.0]), o.size)
                     for i, (o, pose) in enumerate(zip(chosen, poses, strict=True))]
        data = NocsFrame(rgb, depth_to_mm(np.where(wins, depth, 0)), depth_to_mm(composed), mask,
                         coord.astype(np.float32) / 255.0 - 0.5, instances)
        write_frame(out / "00000", frame, data)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    renderer.delete()
    return seconds, cpu_seconds


def pass_costs(config: RenderConfig, out: Path, rounds: int) -> dict[str, float]:
    """CPU seconds per pass (all threads) of kgdata's renderer on frames of ``config``'s work,
    the instance pass also through pyrender's own segmentation read-back, alternated with it
    on the same posed objects so that load on the machine weighs on both alike (run it in a
    worker process: llvmpipe in the drawing thread, as in the stage's workers)."""
    from kgdata.io.models import list_models
    from kgdata.render.pool import worker_renderer
    from kgdata.render.shadows import shadow_map

    objects, _ = model_pool(list_models(config.models[0]), config)
    source = find_backgrounds(config.backgrounds[0])[0]
    background = load_background(source, config.width, config.height)
    support = support_region(background, find_plane(
        background, config.plane, np.random.default_rng(0)), config.plane)
    rng = np.random.default_rng(1)
    renderer = worker_renderer(config.width, config.height)
    renderer.set_intrinsics(background.intrinsics)
    seconds = dict.fromkeys(("instances", "instances, pyrender's read", "normals", "albedo",
                             "light depth"), 0.0)
    for _ in range(rounds):
        chosen = [scene_object(objects[i], config, rng, out)
                  for i in rng.choice(len(objects), config.objects, replace=False)]
        renderer.set_objects([o.spec.mesh for o in chosen], [o.appearance for o in chosen])
        placer = Placer([o.spec for o in chosen], support, background.intrinsics,
                        config.placement_tries)
        poses, _ = placer.place_all(rng, [o.entry.model_id for o in chosen])
        for index, pose in enumerate(poses):
            renderer.set_pose(index, pose)
        seg_map = {node: [i + 1] * 3 for i, node in enumerate(renderer._objects)}
        shown = [i for i, pose in enumerate(poses) if pose is not None]
        centers = np.stack([poses[i][:3, :3] @ chosen[i].spec.sphere_center + poses[i][:3, 3]
                            for i in shown])
        radii = np.array([chosen[i].spec.sphere_radius for i in shown])
        ids, _ = renderer.render_instances()
        window = shading_window(ids)
        passes = {
            "instances": renderer.render_instances,
            "instances, pyrender's read": lambda m=seg_map: renderer._renderer.render(
                renderer._scene, flags=pyrender.RenderFlags.SEG, seg_node_map=m),
            "normals": lambda w=window: renderer.render_normals(w),
            "albedo": lambda w=window: renderer.render_albedo(w),
            "light depth": lambda c=centers, r=radii: shadow_map(
                renderer, np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5]), c, r),
        }
        for _ in range(5):
            for name, run in passes.items():
                clock = time.process_time()
                run()
                seconds[name] += time.process_time() - clock
    return {name: value / (5 * rounds) for name, value in seconds.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--baseline-frames", type=int, default=10)
    parser.add_argument("--pass-frames", type=int, default=10,
                        help="frames whose passes are timed one by one")
    args = parser.parse_args()
    # the machine's load weighs on every wall-clock figure: printed with them
    print("load average (1, 5, 15 min) at the start: "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run_normalize(NormalizeConfig(), REPO / "samples" / "meshes", tmp / "models",
                      LocalExecutor(2))
        config = RenderConfig(models=[tmp / "models"],
                              backgrounds=[REPO / "samples" / "backgrounds" / "table_000"],
                              frames=args.frames, frames_per_scene=10, objects=5)
        results = {}
        cpu = {}
        for workers in (1, 2):
            start, cpu_start = time.perf_counter(), time.process_time()
            report = run_render(config, tmp / f"out{workers}", LocalExecutor(workers))
            seconds = time.perf_counter() - start
            if workers == 1:  # in this process: CPU time of all its threads (llvmpipe's too)
                cpu["kgdata"] = (time.process_time() - cpu_start) / report["frames_written"]
            results[workers] = report["frames_written"] / seconds
            print(f"kgdata   workers={workers}: {report['frames_written']} frames in "
                  f"{seconds:6.2f} s = {results[workers]:5.1f} frames/s (incl. start-up; "
                  f"{len(report['frames_skipped'])} frames skipped)")
            if workers == 2:
                long_run = (report["frames_written"], seconds)
            if workers == 1:
                timings = report["step_seconds"]
                total = sum(timings.values())
                split = ", ".join(f"{step} {100 * value / total:.0f}% "
                                  f"({1000 * value / report['frames_written']:.1f} ms)"
                                  for step, value in timings.items())
                print(f"  split per frame (1 worker): {split}")
        # the rate once the workers are up: a shorter run's frames and time taken off. It has
        # the same start-up per worker (a GL context, the models) but finds the forkserver
        # (the stage's imports) running already, which the long run started: a lower bound
        short = config.model_copy(update={"frames": max(args.frames // 5, 20)})
        start = time.perf_counter()
        report = run_render(short, tmp / "short2", LocalExecutor(2))
        short_run = (report["frames_written"], time.perf_counter() - start)
        marginal = (long_run[0] - short_run[0]) / (long_run[1] - short_run[1])
        print(f"kgdata   workers=2, start-up excluded: >= {marginal:5.1f} frames/s (the "
              f"{long_run[0]}-frame run's time less a {short_run[0]}-frame run's, "
              f"{short_run[1]:.2f} s)")
        seconds, cpu_seconds = baseline(config, tmp / "baseline", args.baseline_frames)
        cpu["baseline"] = cpu_seconds / args.baseline_frames  # over its wall clock's span
        rate = args.baseline_frames / seconds
        print(f"baseline workers=1: {args.baseline_frames} frames in {seconds:6.2f} s = "
              f"{rate:5.1f} frames/s (one renderer, textured lit PBR + seg + NOCS)")
        print(f"ratio kgdata/baseline: 1 worker {results[1] / rate:.1f}x, "
              f"2 workers {results[2] / rate:.1f}x")
        # wall-clock rates suffer when other work shares the cores; CPU time per frame does less
        for name, value in cpu.items():
            print(f"CPU time per frame {name:8s}: {1000 * value:6.1f} ms -> {2 / value:5.1f} "
                  "frames/s on 2 free cores at full parallel efficiency")
        # in a worker process, as the stage's passes run (llvmpipe in the drawing thread)
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            costs = pool.submit(pass_costs, config, tmp / "passes", args.pass_frames).result()
        print(f"CPU time per pass ({args.pass_frames} frames x 5, one process): "
              + ", ".join(f"{name} {1000 * value:.1f} ms" for name, value in costs.items()))
        ratio = costs["instances"] / costs["instances, pyrender's read"]
        print(f"  instance pass with kgdata's read-back: {ratio:.2f}x the time of pyrender's own")
    print("load average (1, 5, 15 min) at the end: "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()

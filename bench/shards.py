"""Benchmark of ``kgdata shard``: training samples per second read in random order from the
shards (:class:`kgdata.io.shards.ShardReader`, every array) against reading the same samples
from the PNG frames the way SPD's ``PoseDataset.__getitem__`` does (cv2 decode of colour, depth,
mask and coord, the label, ``get_bbox`` crop window, ``choose`` subset, back-projection, NOCS
lookup, crop resize), one process each. Goal: shards >= 20x faster.

Then the trainer-ready path: SPD's whole sample tuple through ``ShardReader.torch(format="spd")``
and a torch ``DataLoader`` with 0 and 2 worker processes, against an SPD-style loader that
builds the same tuple from the frames ``kgdata export nocs`` wrote (PNG decode, label, crop,
normalised CHW colour, mug frame, symmetric rotation; no shard read inside its timed loop),
in one process. Goal: >= 20x. Without torch that part is skipped.

Without ``--scenes`` it runs ``recipes/demo_render.toml`` (20 frames, 5 objects) and builds
small priors first, in a temporary folder.

    .venv/bin/python bench/shards.py [--scenes DIR --priors DIR] [--samples 1000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from kgdata.batch.executors import LocalExecutor
from kgdata.config import PriorConfig, ShardConfig
from kgdata.io.shards import ShardReader
from kgdata.shard.stage import run_shard

REPO = Path(__file__).resolve().parents[1]


def spd_window(bbox: list[int], height: int = 480, width: int = 640) -> tuple[int, ...]:
    """SPD's ``get_bbox`` as written there (640x480, step 40, at most 440)."""
    y1, x1, y2, x2 = bbox
    size = min((max(y2 - y1, x2 - x1) // 40 + 1) * 40, 440)
    center = [(y1 + y2) // 2, (x1 + x2) // 2]
    rmin, rmax = center[0] - int(size / 2), center[0] + int(size / 2)
    cmin, cmax = center[1] - int(size / 2), center[1] + int(size / 2)
    if rmin < 0:
        rmax, rmin = rmax - rmin, 0
    if cmin < 0:
        cmax, cmin = cmax - cmin, 0
    if rmax > height:
        rmin, rmax = rmin - (rmax - height), height
    if cmax > width:
        cmin, cmax = cmin - (cmax - width), width
    return rmin, rmax, cmin, cmax


_MAPS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _pixel_maps(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Row and column index maps, made once (SPD's ``self.ymap``, ``self.xmap``)."""
    if shape not in _MAPS:
        _MAPS[shape] = tuple(np.mgrid[0:shape[0], 0:shape[1]])
    return _MAPS[shape]


def spd_sample(prefix: str, inst_id: int, intrinsics, n_pts: int = 1024, img_size: int = 192,
               inst: dict | None = None):
    """One sample read from the frame files as SPD's loader reads it (``inst``: the label
    entry, else read from ``<prefix>_label.json``)."""
    rgb = cv2.imread(prefix + "_color.png")[:, :, :3][:, :, ::-1]
    depth = cv2.imread(prefix + "_depth.png", -1)
    mask = cv2.imread(prefix + "_mask.png")[:, :, 2]
    coord = cv2.imread(prefix + "_coord.png")[:, :, :3][:, :, (2, 1, 0)]
    coord = np.array(coord, dtype=np.float32) / 255
    coord[:, :, 2] = 1 - coord[:, :, 2]
    if inst is None:
        label = json.loads(Path(prefix + "_label.json").read_text())
        inst = next(i for i in label["instances"] if i["inst_id"] == inst_id)
    rmin, rmax, cmin, cmax = spd_window(inst["bbox"], *mask.shape)
    mask = np.logical_and(mask == inst_id, depth > 0)
    choose = mask[rmin:rmax, cmin:cmax].flatten().nonzero()[0]
    if len(choose) > n_pts:
        c_mask = np.zeros(len(choose), dtype=int)
        c_mask[:n_pts] = 1
        np.random.shuffle(c_mask)
        choose = choose[c_mask.nonzero()]
    else:
        choose = np.pad(choose, (0, n_pts - len(choose)), "wrap")
    fx, fy, cx, cy = intrinsics
    ymap, xmap = _pixel_maps(mask.shape)
    pt2 = depth[rmin:rmax, cmin:cmax].flatten()[choose][:, None] / 1000.0
    pt0 = (xmap[rmin:rmax, cmin:cmax].flatten()[choose][:, None] - cx) * pt2 / fx
    pt1 = (ymap[rmin:rmax, cmin:cmax].flatten()[choose][:, None] - cy) * pt2 / fy
    points = np.concatenate((pt0, pt1, pt2), axis=1).astype(np.float32)
    nocs = coord[rmin:rmax, cmin:cmax, :].reshape((-1, 3))[choose, :] - 0.5
    rgb = cv2.resize(rgb[rmin:rmax, cmin:cmax, :], (img_size, img_size),
                     interpolation=cv2.INTER_LINEAR)
    ratio = img_size / (rmax - rmin)
    col_idx, row_idx = choose % (rmax - rmin), choose // (rmax - rmin)
    choose = (np.floor(row_idx * ratio) * img_size + np.floor(col_idx * ratio)).astype(np.int64)
    return rgb, points, nocs, choose, np.array(inst["sRT"])


def make_inputs(work: Path) -> tuple[Path, Path]:
    """Render the demo recipe and build small priors into ``work``."""
    from kgdata.normalize.stage import run_normalize
    from kgdata.pipeline.recipe import stage_config
    from kgdata.prior.stage import run_prior
    from kgdata.render.stage import run_render

    scenes, models = work / "scenes", work / "models"
    src, normalize = stage_config(REPO / "recipes" / "demo_render.toml", "normalize")
    run_normalize(normalize, src, models, LocalExecutor(2))
    run_render(stage_config(REPO / "recipes" / "demo_render.toml", "render", models=[models],
                            contact_sheet=False), scenes, LocalExecutor(2))
    run_prior(PriorConfig(points=1024, icp_iterations=5, kmeans_iterations=5),
              models, work / "priors", LocalExecutor(2))
    return scenes, work / "priors"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=Path)
    parser.add_argument("--priors", type=Path)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        scenes, priors = (args.scenes, args.priors) if args.scenes else make_inputs(work)
        start = time.perf_counter()
        report = run_shard(ShardConfig(), scenes, priors, work / "shards", LocalExecutor(2))
        print(f"sharded {report['samples']['samples']} samples in "
              f"{time.perf_counter() - start:.1f} s (2 workers)")
        reader = ShardReader(work / "shards", split=None)
        rng = np.random.default_rng(0)
        order = rng.permutation(len(reader))[:args.samples]  # no repeats: no warm chunk cache
        cameras = {}

        keys = [reader[int(i)]["key"] for i in order]  # outside the timings

        def png_pass() -> None:
            for key in keys:
                scene, frame, inst_id = key.split("/")
                if scene not in cameras:
                    camera = json.loads((scenes / scene / "scene_camera.json").read_text())
                    cameras[scene] = [camera[k] for k in ("fx", "fy", "cx", "cy")]
                spd_sample(str(scenes / scene / frame), int(inst_id), cameras[scene])

        def shard_pass() -> None:
            for i in order:
                reader[int(i)]

        assert len(set(keys)) == len(order)
        timings = {}
        for name, run in (("shards", shard_pass), ("PNG frames (SPD loader)", png_pass)):
            best = np.inf
            for _ in range(args.repeat):
                start = time.perf_counter()
                run()
                best = min(best, time.perf_counter() - start)
            timings[name] = len(order) / best
            print(f"{name:>24}: {timings[name]:8.1f} samples/s "
                  f"(best of {args.repeat} x {len(order)} samples in random order)")
        reader.close()
        ratio = timings["shards"] / timings["PNG frames (SPD loader)"]
        print(f"ratio shards / PNG: {ratio:.1f}x (goal >= 20x)")
        trainer_bench(scenes, priors, work, order, keys, args.repeat)


def spd_tuple(prefix: str, label: dict, intrinsics, prior: np.ndarray, n_pts: int = 1024,
              img_size: int = 192) -> tuple:
    """SPD's whole evaluation-mode sample from exported CAMERA frames (``label``: the
    instance's label entry, in memory as SPD's ``_label.pkl`` would be)."""
    rgb, points, nocs, choose, _ = spd_sample(prefix, label["inst_id"], intrinsics, n_pts,
                                              img_size, inst=label)
    image = rgb.astype(np.float32) / 255.0
    image = ((image - np.array([0.485, 0.456, 0.406], np.float32))
             / np.array([0.229, 0.224, 0.225], np.float32)).transpose(2, 0, 1)
    cat_id = label["class_id"] - 1
    rotation = np.array(label["R"])
    if cat_id == 5:
        size = np.array(label["size"])
        shift = np.array([(size[0] - size[2]) / 2, 0, 0])
        half = np.abs(np.stack([size / 2 + shift, -size / 2 + shift])).max(0)
        nocs = (nocs + shift) / np.linalg.norm(2 * half)
    if cat_id in (0, 1, 3):
        tx, ty = rotation[0, 0] + rotation[2, 2], rotation[0, 2] - rotation[2, 0]
        norm = np.hypot(tx, ty)
        s_map = np.array([[tx / norm, 0, -ty / norm], [0, 1, 0], [ty / norm, 0, tx / norm]])
        rotation, nocs = rotation @ s_map, nocs @ s_map
    out = np.eye(4, dtype=np.float32)
    out[:3, :3], out[:3, 3] = label["scale"] * rotation, label["t"]
    return (points, image, choose, cat_id, prior[cat_id], out, nocs.astype(np.float32))


def trainer_bench(scenes: Path, priors: Path, work: Path, order, keys: list[str],
                  repeat: int) -> None:
    """``torch(format="spd")`` through a DataLoader (0 and 2 workers) vs SPD-style PNG reads."""
    try:
        import torch
        from torch.utils.data import DataLoader, Subset
    except ImportError:
        print("torch is not installed: trainer-ready benchmark skipped (pip install kgdata[torch])")
        return
    from kgdata.config import NocsExportConfig
    from kgdata.export.stage import run_export_nocs

    # one intra-op thread, as DataLoader workers have: on a loaded 2-core machine torch's
    # thread pool makes default_collate's torch.stack ~50x slower in the main process
    torch.set_num_threads(1)

    record = run_export_nocs(NocsExportConfig(val_fraction=0.0, remainder="drop"), scenes,
                             work / "export", LocalExecutor(2))
    exported = {source: name for name, source in record["frames"].items()}
    from kgdata.io.priors import list_categories, read_category, spd_mean_points_emb

    models = {p.category: p.model for p in map(read_category, list_categories(priors))}
    prior = spd_mean_points_emb(models, len(next(iter(models.values()))))[0]  # SPD's assets/
    jobs = []  # everything the SPD-style loader needs, prepared outside its timed loop
    for key in keys:
        scene, frame, inst_id = key.split("/")
        if f"{scene}/{frame}" not in exported:
            continue
        label = json.loads((scenes / scene / f"{frame}_label.json").read_text())
        camera = json.loads((scenes / scene / "scene_camera.json").read_text())
        inst = next(i for i in label["instances"] if i["inst_id"] == int(inst_id))
        jobs.append((str(work / "export" / "CAMERA" / exported[f"{scene}/{frame}"]), inst,
                     [camera[k] for k in ("fx", "fy", "cx", "cy")]))

    def png_pass() -> None:
        for prefix, inst, intrinsics in jobs:
            spd_tuple(prefix, inst, intrinsics, prior)

    dataset = Subset(ShardReader(work / "shards", split=None).torch(format="spd"),
                     [int(i) for i in order])
    rates = {}
    for workers in (0, 2):
        loader = DataLoader(dataset, batch_size=16, num_workers=workers,
                            persistent_workers=workers > 0)
        best = np.inf
        for _ in range(repeat):
            start = time.perf_counter()
            count = sum(len(batch[0]) for batch in loader)
            best = min(best, time.perf_counter() - start)
        rates[workers] = count / best
        print(f"{'torch spd, ' + str(workers) + ' workers':>24}: {rates[workers]:8.1f} samples/s "
              f"(best of {repeat} x {count}, batches of 16)")
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        png_pass()
        best = min(best, time.perf_counter() - start)
    baseline = len(jobs) / best
    print(f"{'exported PNG (SPD tuple)':>24}: {baseline:8.1f} samples/s (best of {repeat} x "
          f"{len(jobs)}, one process)")
    for workers, rate in rates.items():
        print(f"ratio torch spd ({workers} workers) / exported PNG: {rate / baseline:.1f}x "
              "(goal >= 20x)")
    del torch


if __name__ == "__main__":
    main()

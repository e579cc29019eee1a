"""Benchmark of ``kgdata ingest nocs`` on the released frames of the test data set.

Prints frames per second of the whole stage (read, fit every instance, write kgdata's frame
files, labels and records) in one process and on 2 workers, against SPD's own annotation of the
same frames in one process: ``preprocess/pose_data.py``'s ``process_data`` (mask, NOCS map,
meta) and ``lib/align.py``'s ``align_nocs_to_depth`` (RANSAC Umeyama per instance), imported
from ``../shared/consumers/object-deformnet``. The baseline writes nothing (SPD pickles a
small ``_label.pkl``), so it measures the annotation kgdata replaces, not a copy of the frames.

SPD's ``load_depth`` multiplies a uint8 channel by 256, which numpy 2 refuses for CAMERA's RGBA
depth: the baseline decodes it the same way (``G·256 + R`` in cv2's BGR indexing, 32001 = 0)
after a cast to uint16, and calls ``load_depth`` itself for REAL's uint16 depth.

    .venv/bin/python bench/ingest.py [--data ../shared/data/nocs_released] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from kgdata.batch.executors import LocalExecutor
from kgdata.config import IngestNocsConfig
from kgdata.ingest.stage import run_ingest_nocs

REPO = Path(__file__).resolve().parents[1]
SPD = REPO.parent / "shared" / "consumers" / "object-deformnet"
INTRINSICS = {"CAMERA": np.array([[577.5, 0, 319.5], [0, 577.5, 239.5], [0, 0, 1]]),
              "Real": np.array([[591.0125, 0, 322.525], [0, 590.16775, 244.11084], [0, 0, 1]])}


def spd_modules():
    """SPD's ``pose_data``, ``align`` and ``utils`` modules, imported from its folder."""
    sys.path[:0] = [str(SPD / "lib"), str(SPD / "preprocess")]
    import align
    import pose_data
    import utils
    return pose_data, align, utils


def complete_frames(root: Path) -> list[tuple[str, str]]:
    """``(dataset, stem)`` of every released frame with all five files (SPD's ``all_exist``)."""
    found = []
    for dataset in ("CAMERA", "Real"):
        for meta in sorted((root / dataset).glob("*/*/*_meta.txt")):
            stem = str(meta)[: -len("_meta.txt")]
            if all(Path(f"{stem}_{s}.png").is_file() for s in ("color", "coord", "depth", "mask")):
                found.append((dataset, stem))
    return found


def spd_depth(stem: str, utils) -> np.ndarray:
    """The frame's depth as SPD's ``load_depth`` gives it (RGBA decoded after a uint16 cast)."""
    image = cv2.imread(stem + "_depth.png", -1)
    if image.ndim == 2:
        return utils.load_depth(stem)
    depth = image[:, :, 1].astype(np.uint16) * 256 + image[:, :, 2].astype(np.uint16)
    return np.where(depth == 32001, 0, depth).astype(np.uint16)


def spd_annotate(frames: list[tuple[str, str]]) -> float:
    """Seconds for SPD's annotation of ``frames`` (process_data + align_nocs_to_depth)."""
    pose_data, align, utils = spd_modules()
    np.random.seed(0)
    start = time.perf_counter()
    for dataset, stem in frames:
        depth = spd_depth(stem, utils)
        masks, coords, _, instance_ids, _, _ = pose_data.process_data(stem, depth)
        if instance_ids is not None:
            align.align_nocs_to_depth(masks, coords, depth, INTRINSICS[dataset], instance_ids,
                                      stem)
    return time.perf_counter() - start


def kgdata_ingest(root: Path, workers: int) -> tuple[float, int]:
    """Seconds for a fresh ``kgdata ingest nocs`` of ``root``, and the frames it wrote."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        report = run_ingest_nocs(IngestNocsConfig(), root, Path(tmp) / "run",
                                 LocalExecutor(workers))
        return time.perf_counter() - start, report["counts"]["done"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path,
                        default=REPO.parent / "shared" / "data" / "nocs_released")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    frames = complete_frames(args.data)
    spd = min(spd_annotate(frames) for _ in range(args.repeat))
    ours = {w: min(kgdata_ingest(args.data, w) for _ in range(args.repeat)) for w in (1, 2)}
    written = ours[1][1]
    assert written == len(frames), (written, len(frames))
    print(f"frames: {len(frames)} (CAMERA {sum(d == 'CAMERA' for d, _ in frames)}, "
          f"REAL {sum(d == 'Real' for d, _ in frames)}), best of {args.repeat}")
    print(f"SPD pose_data annotation, 1 process: {len(frames) / spd:7.2f} frames/s")
    for workers, (seconds, _) in ours.items():
        rate = written / seconds
        print(f"kgdata ingest nocs, {workers} worker(s):  {rate:7.2f} frames/s  "
              f"({rate / (len(frames) / spd):.2f}x SPD)")


if __name__ == "__main__":
    main()

"""The ingest stage's entry point: a released NOCS data root (CAMERA25, REAL275) -> a kgdata run.

``run_ingest_nocs(config, data_root, out_dir)`` writes::

    <out>/scenes/<scene:05d>/<frame:04d>_*   kgdata's frame layout (:mod:`kgdata.ingest.nocs`)
    <out>/scenes/<scene:05d>/scene_camera.json  the split's intrinsics and ``source``
                                             (``split``, the released scene folder)
    <out>/models/<category>/<model_id>/     the released models the frames use, where the
                                             release has them (:mod:`kgdata.ingest.models`)
    <out>/report.json                        :func:`kgdata.batch.runner.batch_report` of the
                                             frames, plus ``models`` (its counts and failures),
                                             ``splits``, ``scenes`` {scene: released folder},
                                             ``instances`` (every fitted instance's figures,
                                             with its frame), ``left_out``, ``worst_fit_vs_
                                             ground_truth``

Scene numbers: the released folder's number plus the split's offset (camera/train 0,
camera/val 30000, real/train 40000, real/test 45000: CAMERA25 has 27500 and 2500 folders,
REAL275 7 and 6 scenes), so a scene keeps its number whichever splits a run takes.

1. **Checks**, before anything is written: the root has at least one of the requested splits
   (else it is not NOCS's layout), the output lies outside the root, no run holds it.
2. **Models**: one unit per released model that a labelled class (1..6) line of a meta names.
3. **Frames**: one unit per released frame (any ``_meta.txt``), resumed frame by frame
   (a frame whose ``_ingest.json`` records its input hash is skipped). A frame that fails
   (missing or corrupt file, bad meta, sizes that differ, a mask id without meta line, no
   instance labelled) is recorded in the report with the file at fault; the others go on.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import kgdata
from kgdata.batch.executors import Executor
from kgdata.batch.runner import batch_report, failure_record, run_batch
from kgdata.batch.units import UnitResult
from kgdata.categories import SPD_ORDER
from kgdata.config import IngestNocsConfig
from kgdata.errors import InputError
from kgdata.ingest import STAGE
from kgdata.ingest.models import ModelUnit, ingest_model
from kgdata.ingest.nocs import FrameUnit, ModelRef, ingest_frame
from kgdata.io.atomic import write_json
from kgdata.io.hashing import input_hash
from kgdata.io.lock import refuse_if_running, tree_relation
from kgdata.io.nocs import write_scene_camera
from kgdata.io.nocs_release import (
    SPLITS,
    ReleaseSplit,
    release_frames,
    release_meta,
    release_model_files,
    release_scenes,
)
from kgdata.verify.checks import NOCS_INTRINSICS

#: First output scene number of each split, and how many folders it may hold.
SCENE_OFFSETS = {"camera/train": (0, 30000), "camera/val": (30000, 10000),
                 "real/train": (40000, 5000), "real/test": (45000, 5000)}


def refuse_output_inside(data_root: Path, out_dir: Path) -> None:
    """Refuse an output folder that is the data root or lies inside it, as written or with
    links resolved (a link in the root leads out of it).

    Raises
    ------
    InputError
        Naming the output folder.
    """
    if tree_relation(out_dir, data_root, as_written=True) in ("is", "lies inside"):
        raise InputError(out_dir, f"the output lies inside the released data at {data_root}: "
                         "choose a folder outside it")


def present_splits(data_root: Path, config: IngestNocsConfig) -> list[ReleaseSplit]:
    """The requested splits whose folder the root has.

    Raises
    ------
    InputError
        The root is not a folder, or holds none of them (not NOCS's layout).
    """
    root = Path(data_root)
    if not root.is_dir():
        raise InputError(root, "data root not found")
    found = [SPLITS[name] for name in config.splits if (root / SPLITS[name].frames).is_dir()]
    if not found:
        wanted = ", ".join(SPLITS[n].frames for n in config.splits)
        raise InputError(root, f"not NOCS's layout: none of {wanted} is here")
    return found


def frame_files(root: Path, split: ReleaseSplit, scene_dir: Path, frame: int) -> dict[str, Path]:
    """The released files of one frame (the optional ones only where they exist)."""
    stem = scene_dir / f"{frame:04d}"
    files = {s: Path(f"{stem}_{s}.{'txt' if s == 'meta' else 'png'}")
             for s in ("color", "depth", "mask", "coord", "meta")}
    if split.composed:
        composed = root / split.composed / scene_dir.name / f"{frame:04d}_composed.png"
        if composed.is_file():
            files["composed"] = composed
    if split.ground_truth:
        gt = root / split.ground_truth.format(scene=scene_dir.name, frame=f"{frame:04d}")
        if gt.is_file():
            files["gt"] = gt
    return files


def frame_models(files: dict[str, Path], split: ReleaseSplit) -> list[tuple[str, int, str, str]]:
    """``(category, class_id, synset, model_id)`` of the labelled (class 1..6) lines of a
    frame's meta; none when it cannot be read (the frame then fails on its own)."""
    try:
        rows = release_meta(files["meta"], split.real)
    except InputError:
        return []
    return [(SPD_ORDER[r.class_id - 1], r.class_id, r.synset, r.model_id) for r in rows
            if r.class_id]


def model_unit(root: Path, split: ReleaseSplit, named: tuple[str, int, str, str],
               out_dir: Path, config: IngestNocsConfig) -> ModelUnit | None:
    """The unit of one model a meta names, or ``None`` when the release does not hold it."""
    category, class_id, synset, model_id = named
    sources = release_model_files(root, split, synset, model_id)
    if not sources:
        return None
    digest = input_hash({"version": kgdata.__version__, "split": split.name,
                         "points": config.model_points, "seed": config.seed}, sources)
    return ModelUnit(category, class_id, model_id, tuple(sources), split.real,
                     out_dir / "models" / category / model_id, config, digest)


def model_ref(folder: Path, scenes_dir: Path) -> ModelRef:
    """A written model as frames refer to it (its ``bbox.txt``: size and largest |z|)."""
    bbox = np.loadtxt(folder / "bbox.txt").reshape(2, 3)
    return ModelRef(os.path.relpath(folder, scenes_dir), tuple((bbox[0] - bbox[1]).tolist()),
                    float(np.abs(bbox[:, 2]).max()))


def worst_differences(instances: list[dict]) -> dict[str, float]:
    """The largest fit-vs-ground-truth differences of the instances that have one."""
    found = [i["fit_vs_ground_truth"] for i in instances if "fit_vs_ground_truth" in i]
    return {k: max(d[k] for d in found) for k in found[0]} if found else {}


def run_ingest_nocs(config: IngestNocsConfig, data_root: Path, out_dir: Path,
                    executor: Executor | None = None, *, strict: bool = False,
                    on_start: Callable[[int], None] | None = None,
                    on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Ingest the released splits of ``data_root`` into ``out_dir`` (module docstring) and
    write ``report.json``.

    Parameters
    ----------
    executor
        Where the units run; default: the current one, else local processes on every CPU.
    strict
        Stop at the first failed unit (:class:`~kgdata.batch.runner.BatchAborted`).
    on_start, on_result
        Progress callbacks: the number of units (models and frames), each result.

    Raises
    ------
    InputError
        Not NOCS's layout, or an output inside the data root; nothing is written then.
    """
    start = time.perf_counter()
    root, out_dir = Path(data_root), Path(out_dir)
    refuse_output_inside(root, out_dir)
    splits = present_splits(root, config)
    refuse_if_running(out_dir)
    scenes_dir = out_dir / "scenes"
    warnings = [f"split {name} not in {root}" for name in config.splits
                if SPLITS[name] not in splits]
    planned, model_units, scenes = [], {}, {}
    for split in splits:
        offset, capacity = SCENE_OFFSETS[split.name]
        for number, scene_dir in release_scenes(root, split):
            if number >= capacity:
                warnings.append(f"{scene_dir}: scene number {number} beyond the "
                                f"{capacity} this split may hold; left out")
                continue
            scene = f"{offset + number:05d}"
            scenes[scene] = (split, f"{split.frames}/{scene_dir.name}")
            for frame in release_frames(scene_dir):
                files = frame_files(root, split, scene_dir, frame)
                named = frame_models(files, split)
                for entry in named:
                    key = f"models/{entry[0]}/{entry[3]}"
                    if key not in model_units:
                        model_units[key] = model_unit(root, split, entry, out_dir, config)
                planned.append((split, scene, scene_dir, frame, files,
                                sorted({f"models/{e[0]}/{e[3]}" for e in named})))
    model_units = {k: u for k, u in sorted(model_units.items()) if u is not None}
    for scene, (split, released) in scenes.items():
        write_scene_camera(scenes_dir / scene, {
            **NOCS_INTRINSICS["real" if split.real else "camera"].to_json(),
            "source": {"split": split.name, "folder": released}})
    if on_start is not None:
        on_start(len(model_units) + len(planned))
    model_results = run_batch(ingest_model, list(model_units.items()), executor,
                              strict=strict, on_result=on_result)
    refs = {r.key: model_ref(out_dir / r.key, scenes_dir) for r in model_results
            if r.status != "failed"}
    units = []
    for split, scene, scene_dir, frame, files, model_keys in planned:
        key = f"{scene}/{frame:04d}"
        models = {k.rsplit("/", 1)[1]: refs[k] for k in model_keys if k in refs}
        payload = {"version": kgdata.__version__, "stage": STAGE,
                   "options": config.fingerprint(), "split": split.name, "scene": scene,
                   "files": sorted(files),
                   "models": {k: [v.path, list(v.size), v.body_radius]
                              for k, v in sorted(models.items())}}
        units.append((key, FrameUnit(key, split.name, split.real,
                                     f"{split.frames}/{scene_dir.name}/{frame:04d}", files,
                                     scenes_dir / scene, frame,
                                     NOCS_INTRINSICS["real" if split.real else "camera"],
                                     config, models, payload)))
    results = run_batch(ingest_frame, units, executor, strict=strict, on_result=on_result)
    report = batch_report(STAGE, results, root, config, time.perf_counter() - start)
    instances = [dict(i, frame=r.key) for r in results for i in r.info.get("instances", [])]
    report.update({
        "warnings": {"stage": warnings, **report["warnings"]} if warnings else report["warnings"],
        "models": {"counts": {s: sum(r.status == s for r in model_results)
                              for s in ("done", "skipped", "failed")},
                   "failed": [failure_record(r) for r in model_results if r.status == "failed"]},
        "splits": {s.name: sum(u.split == s.name for _, u in units) for s in splits},
        "scenes": {scene: released for scene, (_, released) in scenes.items()},
        "instances": instances,
        "left_out": [dict(i, frame=r.key) for r in results for i in r.info.get("left_out", [])],
        "worst_fit_vs_ground_truth": worst_differences(instances),
        "model_absent": sum(bool(i["model_absent"]) for i in instances),
    })
    write_json(out_dir / "report.json", report)
    return report

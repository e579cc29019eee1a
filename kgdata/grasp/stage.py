"""The grasp stages' entry points: ``grasp objects`` (labels of normalised models, from
:mod:`kgdata.grasp.objects`) and ``grasp scenes`` (graspness of rendered frames).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from kgdata.batch.executors import Executor
from kgdata.batch.runner import batch_report, run_batch
from kgdata.batch.units import UnitResult
from kgdata.config import GraspObjectsConfig, GraspScenesConfig
from kgdata.errors import InputError
from kgdata.grasp.force_closure import FRICTION_LEVELS
from kgdata.grasp.gripper import load_gripper
from kgdata.grasp.objects import (
    STAGE,
    BlockUnit,
    ObjectJob,
    finish_object,
    input_hash,
    label_block,
    label_path,
    prepared,
)
from kgdata.grasp.scenes import STAGE as SCENES_STAGE
from kgdata.grasp.scenes import FrameUnit, label_frame
from kgdata.io import nocs
from kgdata.io.atomic import write_json
from kgdata.io.grasps import is_graspnet_label_folder, read_label_record
from kgdata.io.lock import refuse_if_running
from kgdata.io.models import list_models


def run_grasp_objects(config: GraspObjectsConfig, models_dir: Path, out_dir: Path,
                      executor: Executor | None = None, *, strict: bool = False,
                      on_start: Callable[[int], None] | None = None,
                      on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Label every normalised model under ``models_dir``; write ``summary.json``.

    The units are blocks of grasp points (``on_start`` gets their number); the report counts
    instances.

    Instances whose label record has the current input hash are skipped. Returns the report:
    ``counts`` (done/skipped/failed instances), ``failed``, ``warnings``, ``per_mu`` totals,
    ``instances`` {key: counts}, ``candidates_per_s``.
    """
    models_dir, out_dir = Path(models_dir), Path(out_dir)
    refuse_if_running(out_dir)
    gripper = load_gripper(config.gripper)
    folders = list_models(models_dir)
    if not folders:
        raise InputError(models_dir, "no normalised models (<category>/<instance>/meta.json)")
    start_clock = time.perf_counter()
    results: dict[str, UnitResult] = {}
    jobs, units = {}, []
    for folder in folders:
        job = ObjectJob(folder, out_dir, config, gripper)
        digest = input_hash(folder, config, gripper)
        record = read_label_record(job.label_path)
        if record is not None and record.get("input_hash") == digest \
                and job.label_path.is_file():
            # parts left by a run killed after its record was written
            shutil.rmtree(job.parts_dir, ignore_errors=True)
            results[job.key] = UnitResult(job.key, "skipped", warnings=record["warnings"])
            continue
        try:
            count = len(prepared(job).grasp_points)
        except InputError as exc:
            results[job.key] = UnitResult(job.key, "failed", path=exc.path, reason=exc.reason)
            continue
        blocks = [BlockUnit(job, s, min(s + config.block_points, count), digest)
                  for s in range(0, count, config.block_points)]
        jobs[job.key] = (job, blocks, digest)
        units += [(f"{job.key}#{b.start:07d}", b) for b in blocks]
    if on_start is not None:
        on_start(len(units))
    block_results = run_batch(label_block, units, executor, strict=strict, on_result=on_result)
    by_job: dict[str, list[UnitResult]] = {}
    for result in block_results:
        by_job.setdefault(result.key.split("#")[0], []).append(result)
    records = {}
    for key, (job, blocks, digest) in jobs.items():
        outcomes = by_job.get(key, [])
        failed = [r for r in outcomes if r.status == "failed"]
        if failed:
            results[key] = UnitResult(key, "failed", path=failed[0].path, reason=failed[0].reason)
            continue
        seconds = sum(r.info.get("label_seconds", 0.0) for r in outcomes)
        records[key] = finish_object(job, blocks, digest)
        results[key] = UnitResult(key, "done", warnings=records[key]["warnings"],
                                  info={"timings": {"label": seconds}},
                                  compile_seconds=sum(r.compile_seconds for r in outcomes))
    report = batch_report(STAGE, sorted(results.values(), key=lambda r: r.key), models_dir,
                          config, time.perf_counter() - start_clock)
    report["gripper"] = gripper.model_dump(mode="json")
    for key in report["done"] + report["skipped"]:
        record = records.get(key) or read_label_record(label_path(out_dir, key))
        if record:
            report.setdefault("instances", {})[key] = record["counts"]
    per_mu = {f"{level:.1f}": 0 for level in FRICTION_LEVELS}
    for counts in report.get("instances", {}).values():
        for level, value in counts["per_mu"].items():
            per_mu[level] += value
    report["per_mu"] = per_mu
    label_seconds = sum(r.info.get("label_seconds", 0.0) for r in block_results)
    candidates = sum(r.info.get("candidates", 0) for r in block_results)
    report["candidates"] = candidates
    report["candidates_per_s"] = {
        "per_worker": round(candidates / label_seconds, 1) if label_seconds else None,
        "wall": round(candidates / report["seconds"], 1) if candidates else None}
    write_json(out_dir / "summary.json", report)
    return report


def run_grasp_scenes(config: GraspScenesConfig, scenes_dir: Path, labels_dir: Path,
                     out_dir: Path, executor: Executor | None = None, *, strict: bool = False,
                     on_start: Callable[[int], None] | None = None,
                     on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Scene collision labels and graspness of every frame under ``scenes_dir`` (one unit per
    frame, :func:`kgdata.grasp.scenes.label_frame`); write ``report.json`` into ``out_dir``.

    A frame whose ``_graspness.npz`` has the current input hash is skipped, so a killed run
    goes on at the first frame it had not finished. Returns the report: the batch's counts,
    ``failed``, ``warnings`` and ``frames`` {key: candidates, FCL checks, certified, seconds,
    compile_seconds}.
    """
    scenes_dir, labels_dir, out_dir = Path(scenes_dir), Path(labels_dir), Path(out_dir)
    refuse_if_running(out_dir)
    if not scenes_dir.is_dir():
        raise InputError(scenes_dir, "not a folder of scenes")
    if is_graspnet_label_folder(labels_dir):
        raise InputError(labels_dir, "a GraspNet layout's grasp_label folder (<obj>_labels.npz, "
                         "no <category>/<instance>.json records), not the output of kgdata "
                         "grasp objects: name that folder with --labels")
    gripper = None if config.gripper is None else load_gripper(config.gripper)
    units = [(f"{scene.name}/{frame:04d}",
              FrameUnit(scene, frame, labels_dir, out_dir, config, gripper))
             for scene in nocs.scene_dirs(scenes_dir) for frame in nocs.frame_indices(scene)]
    if not units:
        raise InputError(scenes_dir, "no frames (<scene:05d>/<frame:04d>_meta.txt)")
    if on_start is not None:
        on_start(len(units))
    clock = time.perf_counter()
    results = run_batch(label_frame, units, executor, strict=strict, on_result=on_result)
    report = batch_report(SCENES_STAGE, results, scenes_dir, config,
                          time.perf_counter() - clock)
    report.update(labels=str(labels_dir), frames={
        r.key: {"candidates": r.info.get("candidates"), "checks": r.info.get("checks"),
                "certified": r.info.get("certified"), "seconds": round(r.seconds, 3),
                "compile_seconds": round(r.compile_seconds, 3)}
        for r in results if r.status == "done"})
    write_json(out_dir / "report.json", report)
    return report

"""The verify stage's entry point: every frame of a NOCS-format dataset checked, one work unit
per frame (:func:`kgdata.verify.checks.verify_frame`). It only reads: no output folder."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kgdata.batch.executors import Executor
from kgdata.batch.runner import batch_report, run_batch
from kgdata.batch.units import UnitResult
from kgdata.config import VerifyConfig
from kgdata.errors import InputError
from kgdata.io import nocs
from kgdata.render.camera import Intrinsics
from kgdata.stages import VERIFY
from kgdata.verify.checks import scene_intrinsics, verify_frame

STAGE = VERIFY.name


@dataclass(frozen=True)
class FrameUnit:
    """One frame to check."""

    scene_dir: Path
    frame: int
    intrinsics: Intrinsics
    config: VerifyConfig
    labelled: bool


def verify_unit(unit: FrameUnit) -> UnitResult:
    """Check one frame: ``done`` when it passed, else ``failed`` with its problems."""
    check = verify_frame(unit.scene_dir, unit.frame, unit.intrinsics, unit.config,
                         unit.labelled)
    info = {"problems": check.problems, "instances": check.instances}
    if check.problems:
        return UnitResult(check.frame, "failed", reason="; ".join(check.problems), info=info)
    return UnitResult(check.frame, "done", info=info)


def worst_errors(instances: list[dict]) -> dict[str, float]:
    """The largest rotation (deg), translation (cm) and scale errors and the smallest 3D IoU
    of the pose checks (empty without any)."""
    if not instances:
        return {}
    return {"rotation_deg": max(i["rotation_deg"] for i in instances),
            "translation_cm": max(i["translation_cm"] for i in instances),
            "scale_error": max(i["scale_error"] for i in instances),
            "iou": min(i["iou"] for i in instances)}


def run_verify(config: VerifyConfig, scenes_dir: Path, executor: Executor | None = None, *,
               strict: bool = False, on_start: Callable[[int], None] | None = None,
               on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Check every frame of every scene folder under ``scenes_dir``.

    A scene whose camera cannot be read fails as a whole (key: the scene folder's name).

    Returns
    -------
    The report every stage returns (:func:`kgdata.batch.runner.batch_report`: ``counts``
    frames passed/failed, ``failed`` [{key, path, reason}] with the frame's ``problems``), and
    ``frames`` (checked), ``instances`` (every pose check, with its frame), ``worst`` (largest
    errors, smallest IoU), ``ok``. Unlike the other stages, it writes no ``report.json``.

    Raises
    ------
    InputError
        ``scenes_dir`` is not a folder.
    """
    root = Path(scenes_dir)
    if not root.is_dir():
        raise InputError(root, "dataset folder not found")
    start = time.perf_counter()
    scene_failures, units = [], []
    for scene_dir in nocs.scene_dirs(root):
        try:
            camera = scene_intrinsics(scene_dir, config.intrinsics)
        except InputError as exc:
            scene_failures.append(UnitResult(scene_dir.name, "failed", reason=exc.reason,
                                             info={"problems": [exc.reason], "instances": []}))
            continue
        labelled = nocs.scene_has_labels(scene_dir)
        units += [(f"{scene_dir.name}/{frame:04d}",
                   FrameUnit(scene_dir, frame, camera, config, labelled))
                  for frame in nocs.frame_stems(scene_dir)]
    if on_start is not None:
        on_start(len(units))
    results = sorted(scene_failures + run_batch(verify_unit, units, executor, strict=strict,
                                                on_result=on_result), key=lambda r: r.key)
    instances = [dict(i, frame=r.key) for r in results for i in r.info["instances"]]
    report = batch_report(STAGE, results, root, config, time.perf_counter() - start)
    problems = {r.key: r.info["problems"] for r in results if r.status == "failed"}
    for failure in report["failed"]:
        failure["problems"] = problems[failure["key"]]
    return {**report, "frames": len(results), "instances": instances,
            "worst": worst_errors(instances), "ok": bool(results) and not report["failed"]}

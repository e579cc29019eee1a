"""The export stages' entry points: a run in the released CAMERA layout
(:mod:`kgdata.export.nocs`) or in GraspNet-1Billion's (:mod:`kgdata.export.graspnet`).

One work unit per frame; everything else (models, lists, priors, ``export.json``) is written in
this process. An export is all or nothing: every check runs before the first file is written,
the files go to a temporary folder renamed at the end (:func:`kgdata.export.common.
staged_output`), and a frame that fails stops the export (so the entry points take no
``strict``): nothing is written then.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import kgdata
from kgdata.batch.executors import Executor
from kgdata.batch.runner import BatchAborted, run_batch
from kgdata.batch.units import UnitResult
from kgdata.config import GraspNetExportConfig, NocsExportConfig
from kgdata.errors import InputError
from kgdata.export.common import ExportError, scenes_folder, stage_folder, staged_output
from kgdata.export.graspnet import EXPORT_FORMAT as GRASPNET_FORMAT
from kgdata.export.graspnet import (
    SceneWrite,
    write_objects,
    write_scene,
)
from kgdata.export.graspnet import plan_export as plan_graspnet
from kgdata.export.nocs import (
    CAMERA_FRAMES,
    SPLITS,
    frame_copies,
    target_name,
    write_frame,
    write_lists,
    write_models,
    write_priors,
)
from kgdata.export.nocs import EXPORT_FORMAT as NOCS_FORMAT
from kgdata.export.nocs import plan_export as plan_nocs
from kgdata.io.atomic import write_json
from kgdata.io.lock import refuse_if_running


def refuse_while_running(run: Path, out: Path) -> None:
    """No export of a run that a ``kgdata run`` is still writing, nor into one."""
    refuse_if_running(run)
    refuse_if_running(out)


def write_units(fn: Callable[[Any], UnitResult], units: Sequence[tuple[str, Any]],
                executor: Executor | None, on_start: Callable[[int], None] | None,
                on_result: Callable[[UnitResult], None] | None,
                files: dict[str, int]) -> None:
    """Run the frame units, adding their ``info["files"]`` counts to ``files``.

    Raises
    ------
    InputError, ExportError
        The first frame that failed (its file and reason, when known).
    """
    if on_start is not None:
        on_start(len(units))
    try:
        results = run_batch(fn, units, executor, strict=True, on_result=on_result)
    except BatchAborted as exc:
        failure = exc.result
        if failure.path:
            raise InputError(Path(failure.path), failure.reason) from None
        raise ExportError(f"{failure.key}: {failure.reason}") from None
    for result in results:
        for kind, count in result.info["files"].items():
            files[kind] += count


def run_export_nocs(config: NocsExportConfig, run_dir: Path, out_dir: Path,
                    executor: Executor | None = None, *,
                    on_start: Callable[[int], None] | None = None,
                    on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Export a run (or a render output folder) to the released CAMERA layout at ``out_dir``
    (:mod:`kgdata.export.nocs`). Returns the ``export.json`` record.

    Raises
    ------
    InputError, ExportError
        See :func:`kgdata.export.nocs.plan_export`; also when ``out_dir`` overlaps the run
        or its models, or exists without ``force`` or is not a NOCS export
        (:func:`kgdata.export.common.staged_output`). Nothing is written then.
    """
    start = time.perf_counter()
    run, out = Path(run_dir), Path(out_dir)
    refuse_while_running(run, out)
    plan = plan_nocs(run, config)
    files = {"link": 0, "copy": 0}
    inputs = [run, plan.scenes_dir, stage_folder(run, "priors"), *plan.models.values()]
    with staged_output(out, NOCS_FORMAT, inputs, config.force) as tmp:
        write_units(write_frame, frame_copies(plan, tmp, config.link), executor, on_start,
                    on_result, files)
        models = write_models(plan, tmp, config.link)
        write_lists(plan, tmp)
        priors = write_priors(run, tmp, plan.warnings)
        splits = {}
        for split in SPLITS:
            members = [f for f in plan.frames if f.split == split]
            splits[split] = {"folders": len({f.target[0] for f in members}),
                             "frames": len(members), "models": models.get(split, [])}
        record = {
            "format": NOCS_FORMAT, "kgdata_version": kgdata.__version__,
            "source": {"run": str(run), "scenes": str(plan.scenes_dir), "priors": priors},
            "options": config.model_dump(mode="json", exclude={"force"}),
            "intrinsics": plan.intrinsics, "frames_per_folder": CAMERA_FRAMES,
            "splits": splits,
            "frames": {target_name(f.split, f.target): f.key for f in plan.frames},
            "dropped": plan.dropped, "files": files, "warnings": plan.warnings,
            "seconds": round(time.perf_counter() - start, 3),
        }
        write_json(tmp / "export.json", record)
    return record


def run_export_graspnet(config: GraspNetExportConfig, run_dir: Path, out_dir: Path,
                        executor: Executor | None = None, *,
                        on_start: Callable[[int], None] | None = None,
                        on_result: Callable[[UnitResult], None] | None = None,
                        labels_dir: Path | None = None,
                        graspness_dir: Path | None = None) -> dict[str, Any]:
    """Export a run to GraspNet-1Billion's layout at ``out_dir`` (:mod:`kgdata.export.graspnet`);
    returns the ``export.json`` record. Nothing is written when a check fails.

    Parameters
    ----------
    labels_dir, graspness_dir
        The outputs of ``grasp objects`` and ``grasp scenes`` (default: ``<run>/grasps``,
        ``<run>/graspness``).
    """
    start = time.perf_counter()
    run, out = Path(run_dir), Path(out_dir)
    refuse_while_running(run, out)
    frames, objects, grid = plan_graspnet(run, config, labels_dir, graspness_dir)
    scenes_dir = scenes_folder(run)
    files = {"link": 0, "copy": 0}
    label_dtype = np.uint8 if len(objects) < 255 else np.uint16
    inputs = [run, scenes_dir, labels_dir or run / "grasps", graspness_dir or run / "graspness",
              *(model for _, _, model in objects.values())]
    with staged_output(out, GRASPNET_FORMAT, inputs, config.force) as tmp:
        write_objects(objects, tmp, config.link, files)
        units = [(f"scene_{number:04d}", SceneWrite(plan, number, scenes_dir, tmp, config,
                                                    label_dtype))
                 for number, plan in enumerate(frames)]
        write_units(write_scene, units, executor, on_start, on_result, files)
        record = {
            "format": GRASPNET_FORMAT, "kgdata_version": kgdata.__version__,
            "source": {"run": str(run), "scenes": str(scenes_dir),
                       "labels": str(labels_dir or run / "grasps"),
                       "graspness": str(graspness_dir or run / "graspness")},
            "options": config.model_dump(mode="json", exclude={"force"}),
            "camera": config.camera, "annotations": config.annotations,
            "scenes": {f"scene_{n:04d}": f.key for n, f in enumerate(frames)},
            "objects": {f"{i:03d}": key for i, (key, _, _) in sorted(objects.items())},
            "background_instances": {f.key: f.background_ids for f in frames
                                     if f.background_ids},
            "grid": grid, "files": files, "warnings": [],
            "seconds": round(time.perf_counter() - start, 3),
        }
        write_json(tmp / "export.json", record)
    return record

"""The shard stage's entry point: NOCS frames + priors (+ graspness) -> HDF5 training shards +
``index.json``; one shard is written by :func:`kgdata.shard.writer.write_one_shard`.

1. **Plan** (this process, labels only): every complete frame (``_label.json`` present) of every
   scene; one sample per labelled instance (class 1..6) with at least ``min_points`` visible
   pixels (``visible_px``: mask and depth > 0). Distractors and smaller instances are left out
   and counted in the report. A category without a prior fails the run before any work.
2. **Split by scene**: scene ``name`` goes to ``val`` when ``unit_rng(seed, "shard-split",
   name).random() < val_fraction``, else to ``train``; adding scenes never moves old ones.
3. **Shards**: each split's samples in (scene, frame, inst_id) order, cut into ``per_shard``
   runs; one work unit per shard (run in parallel), which reads its frames one at a time and
   streams the samples into ``<split>-<n:05d>.h5`` (:func:`kgdata.io.shards.write_shard`), so
   memory stays at one frame, the models and the compressed bytes of the shard. Each sample's
   point subset comes from ``unit_rng(seed, "shard", key)``: the bytes do not depend on
   workers or shard size.
4. ``index.json`` (last) and ``report.json``. A frame that cannot be read, or that fails the
   cheap checks of ``kgdata verify`` (:func:`kgdata.verify.checks.frame_array_problems`: mask ids in
   the meta, depth under every visible instance, NOCS inside the box and smooth; files that
   are PNGs), is recorded in the report (the shard goes on without it) and the run counts as
   failed. A frame is any file stem (:func:`kgdata.io.nocs.frame_stems`): one missing any of
   its files is recorded, never dropped silently.

Files: the stage removes only shards it wrote itself, i.e. those listed by the previous
``index.json`` or by ``.kgdata-shards.json`` (the names of a run in progress, written before
the old index is withdrawn, so a killed run still knows them); other ``*.h5`` files in the
folder are left alone. Temporary files of interrupted writes (``.*.tmp.h5``) are removed when
the stage starts. Provenance paths in ``index.json`` are relative to the shard folder, so the
bytes do not depend on where the output tree lies.

Graspness: ``<grasps>/<scene>/<frame>_graspness.npz`` (:mod:`kgdata.io.grasps`; ``grasps``
defaults to the scenes folder) gives each point the ``graspness_map`` value of its pixel; frames
without that file get NaN.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import kgdata
from kgdata.batch.executors import Executor
from kgdata.batch.runner import failure_record, run_batch
from kgdata.batch.units import UnitResult
from kgdata.categories import SPD_ORDER
from kgdata.config import ShardConfig
from kgdata.errors import InputError
from kgdata.io import nocs
from kgdata.io.atomic import clean_temp_files, write_json
from kgdata.io.lock import refuse_if_running
from kgdata.io.priors import list_categories, read_category
from kgdata.io.shards import INDEX_NAME, ShardPriors, write_index
from kgdata.seeding import scene_split
from kgdata.shard.writer import STAGE, FrameRef, ShardUnit, sample_key, write_one_shard

_SHARD_NAME = re.compile(r"^(train|val)-\d{5}\.h5$")


@dataclass
class Plan:
    """The samples of a run, before any image is read.

    Attributes
    ----------
    samples
        ``(scene, frame, inst_id, category)`` in order.
    left_out
        Reason -> sample keys that are not samples.
    failed
        Frames whose label cannot be read: ``{"key", "path", "reason"}``.
    frames
        Complete frames seen.
    models
        ``model_path`` -> one sampled instance that names it (to find its folder).
    """

    samples: list[tuple[str, int, int, str]] = field(default_factory=list)
    left_out: dict[str, list[str]] = field(default_factory=dict)
    failed: list[dict[str, str]] = field(default_factory=list)
    frames: int = 0
    models: dict[str, nocs.NocsInstance] = field(default_factory=dict)


def plan_samples(scenes_dir: Path, config: ShardConfig) -> Plan:
    """Every sample of ``scenes_dir`` from the labels alone (step 1 of the module docstring);
    frames missing any of their files go to ``failed``."""
    plan = Plan()
    for scene_dir in nocs.scene_dirs(scenes_dir):
        for frame in nocs.frame_stems(scene_dir):
            label = nocs.frame_path(scene_dir, frame, "label")
            missing = nocs.missing_files(scene_dir, frame, labelled=True)
            if missing:
                plan.failed.append({"key": f"{scene_dir.name}/{frame:04d}",
                                    "path": str(scene_dir / missing[0]),
                                    "reason": f"incomplete frame: missing {', '.join(missing)}"})
                continue
            try:
                instances = nocs.read_label(label)
            except InputError as exc:
                plan.failed.append({"key": f"{scene_dir.name}/{frame:04d}", "path": exc.path,
                                    "reason": exc.reason})
                continue
            plan.frames += 1
            for inst in sorted(instances, key=lambda i: i.inst_id):
                key = sample_key(scene_dir.name, frame, inst.inst_id)
                if not 1 <= inst.class_id <= len(SPD_ORDER):
                    plan.left_out.setdefault("distractor (class 0)", []).append(key)
                elif inst.visible_px < config.min_points:
                    plan.left_out.setdefault(f"fewer than {config.min_points} visible pixels",
                                             []).append(key)
                else:
                    plan.samples.append((scene_dir.name, frame, inst.inst_id,
                                         SPD_ORDER[inst.class_id - 1]))
                    plan.models.setdefault(inst.model_path, inst)
    return plan


def refuse_missing_models(plan: Plan, scenes_dir: Path, models_dir: Path | None) -> None:
    """One error, before any work, when models that the samples need are not where the labels
    (or ``models_dir``) say: a run moved or copied without its models fails once, not once per
    frame.

    Raises
    ------
    InputError
        Naming the folder the models were looked for in, how many are missing and an example.
    """
    if "" in plan.models:  # an ingested release without obj_models labels no model
        raise InputError(scenes_dir, "some labelled instances have no model (model_path is "
                         "empty: a release ingested without its obj_models); shards carry "
                         "each instance's model points: ingest the release with obj_models")
    missing = [folder for inst in plan.models.values()
               if not ((folder := nocs.model_folder(scenes_dir, inst, models_dir))
                       / "meta.json").is_file()]
    if missing:
        root = models_dir if models_dir is not None else missing[0].parent.parent
        example = f"{missing[0].parent.name}/{missing[0].name}"
        raise InputError(Path(root), f"{len(missing)} of the {len(plan.models)} models the "
                         f"labels name are not here (e.g. {example}): was the run moved "
                         "without its models? Name the normalize output with --models")


def load_priors(priors_dir: Path) -> tuple[ShardPriors, dict[str, str]]:
    """The priors of every category under ``priors_dir`` and the sha256 of each one's
    ``model`` and ``dpm`` arrays."""
    found, digests = {}, {}
    for folder in list_categories(priors_dir):
        prior = read_category(folder)
        model, dpm = prior.model.astype(np.float32), prior.dpm.astype(np.float32)
        found[prior.category] = (model, dpm)
        digests[prior.category] = hashlib.sha256(model.tobytes() + dpm.tobytes()).hexdigest()
    try:
        return ShardPriors.stack(found), digests
    except ValueError as exc:
        raise InputError(priors_dir, str(exc)) from None


def shard_units(plan: Plan, scenes_dir: Path, grasps_dir: Path, out_dir: Path,
                priors: ShardPriors, config: ShardConfig, strict: bool = False,
                models_dir: Path | None = None) -> list[tuple[str, ShardUnit]]:
    """Cut each split's samples into shards of ``per_shard`` (step 3 of the module docstring)."""
    by_split: dict[str, list[tuple[str, int, int, str]]] = {"train": [], "val": []}
    for sample in plan.samples:
        by_split[scene_split(sample[0], config.seed, config.val_fraction)].append(sample)
    units = []
    for split, samples in by_split.items():
        for number, start in enumerate(range(0, len(samples), config.per_shard)):
            frames: dict[tuple[str, int], list[int]] = {}
            for scene, frame, inst_id, _ in samples[start:start + config.per_shard]:
                frames.setdefault((scene, frame), []).append(inst_id)
            name = f"{split}-{number:05d}.h5"
            refs = tuple(FrameRef(s, f, tuple(ids)) for (s, f), ids in frames.items())
            units.append((name, ShardUnit(name, split, refs, scenes_dir, grasps_dir, out_dir,
                                          priors, config, strict, models_dir)))
    return units


#: Names of the shards of a run in progress (see the module docstring).
OWNED_NAME = ".kgdata-shards.json"


def owned_shards(out_dir: Path) -> set[str]:
    """Shard files this stage wrote into ``out_dir``: those of the previous ``index.json``
    and of an interrupted run's ``.kgdata-shards.json`` (plain names inside the folder only)."""
    names: set[str] = set()
    for record, key in ((out_dir / INDEX_NAME, "shards"), (out_dir / OWNED_NAME, "shards")):
        try:
            listed = json.loads(record.read_text("utf-8")).get(key, [])
        except (OSError, ValueError, AttributeError):
            continue
        for item in listed if isinstance(listed, list) else []:
            name = item.get("name") if isinstance(item, dict) else item
            if isinstance(name, str) and _SHARD_NAME.match(name):
                names.add(name)
    return names


def _relative(path: Path, start: Path) -> str:
    """``path`` relative to ``start`` (POSIX separators)."""
    return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(start))).as_posix()


def run_shard(config: ShardConfig, scenes_dir: Path, priors_dir: Path, out_dir: Path,
              executor: Executor | None = None, *, strict: bool = False,
              on_start: Callable[[int], None] | None = None,
              on_result: Callable[[UnitResult], None] | None = None,
              grasps_dir: Path | None = None,
              models_dir: Path | None = None) -> dict[str, Any]:
    """Shard every frame of ``scenes_dir`` into ``out_dir`` (see the module docstring).

    Parameters
    ----------
    scenes_dir
        Output of ``kgdata render`` (``<scene:05d>/<frame:04d>_*``).
    priors_dir
        Output of ``kgdata prior`` (``<category>/{model,dpm}.npy``).
    grasps_dir
        Where ``<scene>/<frame>_graspness.npz`` lie (default ``scenes_dir``).
    models_dir
        The normalize output the labels' models are in (default: as the labels' ``model_path``
        says, else ``<scenes_dir>/../models``: :func:`kgdata.io.nocs.model_folder`).
    on_start, on_result
        Progress callbacks (number of shards; each :class:`UnitResult`).

    Returns
    -------
    The report (also ``out_dir/report.json``); ``report["failed"]`` lists shards and frames
    that could not be used.

    Raises
    ------
    InputError
        No frames, no priors, a sampled category without a prior, or models missing (before
        any work).
    """
    start = time.perf_counter()
    scenes_dir, priors_dir, out_dir = Path(scenes_dir), Path(priors_dir), Path(out_dir)
    grasps_dir = scenes_dir if grasps_dir is None else Path(grasps_dir)
    refuse_if_running(out_dir)
    if not scenes_dir.is_dir() or not nocs.scene_dirs(scenes_dir):
        raise InputError(scenes_dir, "no scene folders (<scene:05d>/; run kgdata render first)")
    priors, digests = load_priors(priors_dir)
    if not priors.categories:
        raise InputError(priors_dir, "no category priors (run kgdata prior first)")
    plan = plan_samples(scenes_dir, config)
    needed = {c for *_, c in plan.samples} - set(priors.categories)
    if needed:
        raise InputError(priors_dir, f"no prior for {', '.join(sorted(needed))} (the scenes "
                         "have instances of it); build it with kgdata prior")
    models_dir = None if models_dir is None else Path(models_dir).absolute()
    refuse_missing_models(plan, scenes_dir, models_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    clean_temp_files(out_dir)
    units = shard_units(plan, scenes_dir, grasps_dir, out_dir, priors, config, strict,
                        models_dir)
    owned = owned_shards(out_dir) | {name for name, _ in units}
    write_json(out_dir / OWNED_NAME, {"shards": sorted(owned)})
    (out_dir / INDEX_NAME).unlink(missing_ok=True)  # the folder is complete when it is back
    if on_start is not None:
        on_start(len(units))
    results = run_batch(write_one_shard, units, executor, strict=strict, on_result=on_result)
    written = [r for r in results if r.status == "done" and r.info["count"]]
    shards = [{"name": r.key, **{k: r.info[k] for k in ("split", "count", "sha256", "bytes",
                                                         "scenes")}} for r in written]
    splits = {split: {"count": sum(s["count"] for s in shards if s["split"] == split),
                      "shards": [s["name"] for s in shards if s["split"] == split],
                      "scenes": sorted({sc for s in shards if s["split"] == split
                                        for sc in s["scenes"]})} for split in ("train", "val")}
    left_out = dict(plan.left_out)
    window_short = [k for r in results for k in r.info.get("left_out", [])]
    if window_short:
        left_out[f"fewer than {config.min_points} valid pixels in the crop window"] = window_short
    counts = {"samples": sum(s["count"] for s in shards), "train": splits["train"]["count"],
              "val": splits["val"]["count"], "left_out": sum(map(len, left_out.values()))}
    provenance = {"scenes": _relative(scenes_dir, out_dir),
                  "priors": _relative(priors_dir, out_dir),
                  "grasps": _relative(grasps_dir, out_dir), "frames": plan.frames,
                  "priors_sha256": digests}
    write_index(out_dir, {"kgdata_version": kgdata.__version__,
                          "options": config.fingerprint(), "provenance": provenance,
                          "shards": shards, "splits": splits, "counts": counts})
    for stale in sorted(owned - {s["name"] for s in shards}):
        (out_dir / stale).unlink(missing_ok=True)  # a shard of an earlier, larger run
    (out_dir / OWNED_NAME).unlink(missing_ok=True)  # index.json lists what is ours now
    failed = plan.failed + [f for r in results for f in r.info.get("failed_frames", [])] + [
        failure_record(r) for r in results if r.status == "failed"]
    report = {"stage": STAGE, "options": config.fingerprint(),
              "kgdata_version": kgdata.__version__,
              "counts": {"done": len(written), "skipped": 0, "failed": len(failed)},
              "samples": counts, "failed": failed, "left_out": left_out,
              "provenance": provenance, "seconds": round(time.perf_counter() - start, 3)}
    write_json(out_dir / "report.json", report)
    return report

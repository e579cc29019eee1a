"""The shard stage's entry point: NOCS frames + priors (+ graspness) -> HDF5 training shards +
``index.json``; one shard is written by :func:`kgdata.shard.writer.write_one_shard`.

1. **Plan** (this process, labels only): every complete frame (``_label.json`` present) of every
   scene; one sample per labelled instance (class 1..6) with at least ``min_points`` visible
   pixels (``visible_px``: mask and depth > 0). Distractors and smaller instances are left out
   and counted in the report. A category without a prior fails the run before any work.
2. **Split by scene**: scene ``name`` goes to ``val`` when ``unit_rng(seed, "shard-split",
   name).random() < val_fraction``, else to ``train``; adding scenes never moves old ones. In a
   run of several sources, an ingested scene follows its released split instead
   (``scene_camera.json`` ``source.split``: camera/val and real/test -> val, camera/train and
   real/train -> train).
3. **Shards**: each split's samples in (source, scene, frame, inst_id) order, cut into ``per_shard``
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

Sources: ``scenes_dir`` alone is the source ``kgdata`` and is written as before sources
existed. With more (``sources``, ``config.sources``: name, scenes folder, weight), each
sample stores its ``source``, its key is ``<source>/<scene>/<frame>/<inst_id>``, each
shard's ``index.json`` entry counts its samples per source, and the index's ``sources`` holds
each one's weight and counts per split (:mod:`kgdata.io.shards`).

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
from kgdata.config.shard import SOURCE_NAME
from kgdata.errors import InputError
from kgdata.io import nocs
from kgdata.io.atomic import clean_temp_files, write_json
from kgdata.io.lock import refuse_if_running
from kgdata.io.priors import list_categories, read_category
from kgdata.io.shard_schema import DEFAULT_SOURCE, INDEX_NAME, SPLITS, is_weight
from kgdata.io.shards import ShardPriors, write_index
from kgdata.seeding import scene_split
from kgdata.shard.writer import (
    STAGE,
    FrameRef,
    SceneSource,
    ShardUnit,
    sample_key,
    write_one_shard,
)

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


_SOURCE_NAME = re.compile(SOURCE_NAME)
#: Released splits (``scene_camera.json`` ``source.split`` of an ingested scene) -> shard split.
RELEASE_SPLITS = {"camera/train": "train", "real/train": "train", "camera/val": "val",
                  "real/test": "val"}


def scene_sources(scenes_dir: Path | None, grasps_dir: Path | None,
                  sources: list[tuple[str, Path, float]]) -> list[SceneSource]:
    """The run's sources: ``scenes_dir`` (when given) as :data:`DEFAULT_SOURCE` of weight 1
    with its graspness in ``grasps_dir``, then ``sources`` (name, scenes folder, weight), each
    with its graspness in its own scenes folder.

    Raises
    ------
    InputError
        Before any work, naming the source: no source, a name that is not a plain word
        (letters, digits, ``_.-``) or is given twice, a weight that is not a finite number
        > 0, a folder without scene folders.
    """
    given = ([] if scenes_dir is None else [(DEFAULT_SOURCE, Path(scenes_dir), 1.0)]) + [
        (name, Path(folder), weight) for name, folder, weight in sources]
    if not given:
        raise InputError(Path("."), "no scenes: give a scenes folder or sources")
    seen: set[str] = set()
    resolved = []
    for name, folder, weight in given:
        where = f"source {name!r}"
        if not isinstance(name, str) or not _SOURCE_NAME.match(name):
            raise InputError(folder, f"{where}: not a plain name (letters, digits, _ . -)")
        if name in seen:
            raise InputError(folder, f"{where}: given twice (source names must differ)")
        seen.add(name)
        if not is_weight(weight):
            raise InputError(folder, f"{where}: weight {weight!r} is not a finite number > 0")
        if not folder.is_dir() or not nocs.scene_dirs(folder):
            raise InputError(folder, f"{where}: no scene folders (<scene:05d>/; run kgdata "
                             "render or kgdata ingest nocs first)")
        grasps = grasps_dir if name == DEFAULT_SOURCE and grasps_dir is not None else folder
        resolved.append(SceneSource(name, folder, Path(grasps), float(weight)))
    return resolved


def release_split(scene_dir: Path) -> str | None:
    """The shard split of an ingested scene from its released split (:data:`RELEASE_SPLITS`,
    as ``scene_camera.json`` records it); ``None`` for a scene without one (kgdata's own)."""
    try:
        released = nocs.read_scene_camera(scene_dir).get("source", {})
    except InputError:
        return None  # the frame itself fails when it is read
    return RELEASE_SPLITS.get(released.get("split")) if isinstance(released, dict) else None


def scene_splits(source: SceneSource, plan: Plan, config: ShardConfig,
                 tagged: bool) -> dict[str, str]:
    """Scene -> split of every sampled scene of ``source`` (step 2 of the module docstring):
    in a run of several sources the released split where there is one, else the scene rule."""
    splits = {}
    for scene in dict.fromkeys(s[0] for s in plan.samples):
        released = release_split(source.scenes_dir / scene) if tagged else None
        splits[scene] = released or scene_split(scene, config.seed, config.val_fraction)
    return splits


def shard_units(plans: list[tuple[SceneSource, Plan]], out_dir: Path, priors: ShardPriors,
                config: ShardConfig, strict: bool = False, models_dir: Path | None = None,
                tagged: bool = False) -> list[tuple[str, ShardUnit]]:
    """Cut each split's samples, source after source, into shards of ``per_shard`` (step 3 of
    the module docstring)."""
    by_split: dict[str, list[tuple[str, str, int, int]]] = {"train": [], "val": []}
    for source, plan in plans:
        splits = scene_splits(source, plan, config, tagged)
        for scene, frame, inst_id, _ in plan.samples:
            by_split[splits[scene]].append((source.name, scene, frame, inst_id))
    sources = {source.name: source for source, _ in plans}
    units = []
    for split, samples in by_split.items():
        for number, start in enumerate(range(0, len(samples), config.per_shard)):
            frames: dict[tuple[str, str, int], list[int]] = {}
            for name, scene, frame, inst_id in samples[start:start + config.per_shard]:
                frames.setdefault((name, scene, frame), []).append(inst_id)
            shard = f"{split}-{number:05d}.h5"
            refs = tuple(FrameRef(s, f, tuple(ids), n) for (n, s, f), ids in frames.items())
            units.append((shard, ShardUnit(shard, split, refs, sources, tagged, out_dir, priors,
                                           config, strict, models_dir)))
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


def source_table(sources: list[SceneSource], shards: list[dict[str, Any]]
                 ) -> dict[str, dict[str, Any]]:
    """``index.json``'s ``sources``: per source its ``weight`` and ``counts`` {split: samples}."""
    return {source.name: {"weight": source.weight,
                          "counts": {split: sum(s["sources"].get(source.name, 0) for s in shards
                                                if s["split"] == split) for split in SPLITS}}
            for source in sources}


def _relative(path: Path, start: Path) -> str:
    """``path`` relative to ``start`` (POSIX separators)."""
    return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(start))).as_posix()


def run_shard(config: ShardConfig, scenes_dir: Path | None, priors_dir: Path, out_dir: Path,
              executor: Executor | None = None, *, strict: bool = False,
              on_start: Callable[[int], None] | None = None,
              on_result: Callable[[UnitResult], None] | None = None,
              grasps_dir: Path | None = None,
              models_dir: Path | None = None,
              sources: list[tuple[str, Path, float]] = ()) -> dict[str, Any]:
    """Shard every frame of ``scenes_dir`` and of ``sources`` into ``out_dir`` (see the module
    docstring).

    Parameters
    ----------
    scenes_dir
        Output of ``kgdata render`` (``<scene:05d>/<frame:04d>_*``): the source named
        ``"kgdata"`` of weight 1; ``None`` when ``sources`` names every folder.
    priors_dir
        Output of ``kgdata prior`` (``<category>/{model,dpm}.npy``).
    grasps_dir
        Where ``scenes_dir``'s ``<scene>/<frame>_graspness.npz`` lie (default ``scenes_dir``;
        each of ``sources`` has its own in its scenes folder).
    models_dir
        The normalize output the labels' models are in (default: as the labels' ``model_path``
        says, else ``<scenes_dir>/../models``: :func:`kgdata.io.nocs.model_folder`).
    sources
        More scene folders, ``(name, folder, weight)``, after ``config.sources``: the run then
        writes each sample's source, prefixes its key with it and splits ingested scenes as
        released (module docstring).
        ``scenes_dir`` alone (or one source named ``"kgdata"``) writes the shards as before.
    on_start, on_result
        Progress callbacks (number of shards; each :class:`UnitResult`).

    Returns
    -------
    The report (also ``out_dir/report.json``); ``report["failed"]`` lists shards and frames
    that could not be used.

    Raises
    ------
    InputError
        No frames, a bad source (:func:`scene_sources`), no priors, a sampled category without
        a prior, or models missing (before any work).
    """
    start = time.perf_counter()
    priors_dir, out_dir = Path(priors_dir), Path(out_dir)
    given = [(s.name, s.scenes, s.weight) for s in config.sources] + list(sources)
    resolved = scene_sources(scenes_dir, grasps_dir, given)
    tagged = [s.name for s in resolved] != [DEFAULT_SOURCE]
    refuse_if_running(out_dir)
    priors, digests = load_priors(priors_dir)
    if not priors.categories:
        raise InputError(priors_dir, "no category priors (run kgdata prior first)")
    plans = [(source, plan_samples(source.scenes_dir, config)) for source in resolved]
    needed = {c for _, plan in plans for *_, c in plan.samples} - set(priors.categories)
    if needed:
        raise InputError(priors_dir, f"no prior for {', '.join(sorted(needed))} (the scenes "
                         "have instances of it); build it with kgdata prior")
    models_dir = None if models_dir is None else Path(models_dir).absolute()
    for source, plan in plans:
        refuse_missing_models(plan, source.scenes_dir, models_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    clean_temp_files(out_dir)
    units = shard_units(plans, out_dir, priors, config, strict, models_dir, tagged)
    owned = owned_shards(out_dir) | {name for name, _ in units}
    write_json(out_dir / OWNED_NAME, {"shards": sorted(owned)})
    (out_dir / INDEX_NAME).unlink(missing_ok=True)  # the folder is complete when it is back
    if on_start is not None:
        on_start(len(units))
    results = run_batch(write_one_shard, units, executor, strict=strict, on_result=on_result)
    written = [r for r in results if r.status == "done" and r.info["count"]]
    shard_keys = ("split", "count", "sha256", "bytes", "scenes", *(("sources",) if tagged else ()))
    shards = [{"name": r.key, **{k: r.info[k] for k in shard_keys}} for r in written]
    splits = {split: {"count": sum(s["count"] for s in shards if s["split"] == split),
                      "shards": [s["name"] for s in shards if s["split"] == split],
                      "scenes": sorted({sc for s in shards if s["split"] == split
                                        for sc in s["scenes"]})} for split in ("train", "val")}
    left_out = {reason: keys for _, plan in plans for reason, keys in plan.left_out.items()}
    if tagged:
        left_out = {}
        for source, plan in plans:
            for reason, keys in plan.left_out.items():
                left_out.setdefault(reason, []).extend(f"{source.name}/{k}" for k in keys)
    window_short = [k for r in results for k in r.info.get("left_out", [])]
    if window_short:
        left_out[f"fewer than {config.min_points} valid pixels in the crop window"] = window_short
    counts = {"samples": sum(s["count"] for s in shards), "train": splits["train"]["count"],
              "val": splits["val"]["count"], "left_out": sum(map(len, left_out.values()))}
    scenes_record: Any = {s.name: _relative(s.scenes_dir, out_dir) for s in resolved}
    grasps_record: Any = {s.name: _relative(s.grasps_dir, out_dir) for s in resolved}
    if not tagged:
        scenes_record, grasps_record = (scenes_record[DEFAULT_SOURCE],
                                        grasps_record[DEFAULT_SOURCE])
    provenance = {"scenes": scenes_record,
                  "priors": _relative(priors_dir, out_dir),
                  "grasps": grasps_record, "frames": sum(p.frames for _, p in plans),
                  "priors_sha256": digests}
    extra = {"sources": source_table(resolved, shards)} if tagged else {}
    write_index(out_dir, {"kgdata_version": kgdata.__version__,
                          "options": config.fingerprint(), "provenance": provenance,
                          "shards": shards, "splits": splits, "counts": counts, **extra})
    for stale in sorted(owned - {s["name"] for s in shards}):
        (out_dir / stale).unlink(missing_ok=True)  # a shard of an earlier, larger run
    (out_dir / OWNED_NAME).unlink(missing_ok=True)  # index.json lists what is ours now
    failed = plan.failed + [f for r in results for f in r.info.get("failed_frames", [])] + [
        failure_record(r) for r in results if r.status == "failed"]
    report = {"stage": STAGE, "options": config.fingerprint(),
              "kgdata_version": kgdata.__version__,
              "counts": {"done": len(written), "skipped": 0, "failed": len(failed)},
              "samples": counts, "failed": failed, "left_out": left_out,
              "provenance": provenance, **extra,
              "seconds": round(time.perf_counter() - start, 3)}
    write_json(out_dir / "report.json", report)
    return report

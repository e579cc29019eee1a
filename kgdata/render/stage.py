"""The render stage's entry point: plan the scenes, run them as a batch, write the report.

The normalised models are listed (:func:`resolve_models`), split into objects and
distractors (:mod:`kgdata.render.pool`), every background's table is found once, and each
scene becomes a :class:`~kgdata.render.scene.SceneUnit` whose input hash covers everything its
frames depend on (options, model and background bytes, its index and frames): the resume
check of :func:`kgdata.render.scene.render_scene`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import kgdata
from kgdata.batch.executors import Executor
from kgdata.batch.runner import run_batch
from kgdata.batch.units import UnitResult
from kgdata.config import RenderConfig
from kgdata.errors import InputError
from kgdata.io.atomic import write_json
from kgdata.io.hashing import input_hash
from kgdata.io.lock import refuse_if_running
from kgdata.io.models import list_models
from kgdata.mesh.load import MESH_SUFFIXES
from kgdata.render import STAGE
from kgdata.render.background import find_backgrounds, find_plane, load_background
from kgdata.render.pool import BackgroundEntry, ModelEntry, model_pool
from kgdata.render.report import render_report
from kgdata.render.scene import SceneUnit, render_scene
from kgdata.seeding import unit_rng


def resolve_models(config: RenderConfig) -> list[Path]:
    """The normalised model folders (``<category>/<instance>`` with ``meta.json``) under the
    config's model folders, in order.

    Raises
    ------
    InputError
        A folder is missing, or holds no normalised model: raw meshes are named as such, with
        the command that normalises them (render reads the NOCS frame and metric size that
        ``kgdata normalize`` writes, and does not make them itself).
    """
    folders = []
    for folder in config.models:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(folder, "model folder not found")
        found = list_models(folder)
        if not found:
            # a raw tree: <category>/<instance>.<mesh> or <category>/<instance>/<file>.<mesh>
            raw = any(path.suffix.lower() in MESH_SUFFIXES
                      for pattern in ("*/*", "*/*/*") for path in folder.glob(pattern))
            raise InputError(folder, (
                "holds raw meshes, not normalised models: normalise them first "
                f"(`kgdata normalize {folder} --out MODELS`, then render MODELS; or a recipe "
                "whose stages start with normalize, as recipes/demo_render.toml)") if raw else
                "holds no normalised models (<category>/<instance>/meta.json from kgdata "
                "normalize)")
        folders += found
    return folders


def prepare_backgrounds(config: RenderConfig) -> tuple[list[BackgroundEntry], dict[str, str]]:
    """Load every background and find its table; unusable ones are returned with the reason."""
    usable, skipped = [], {}
    for folder in config.backgrounds:
        try:
            sources = find_backgrounds(Path(folder))
        except InputError as exc:
            skipped[str(folder)] = str(exc)
            continue
        for source in sources:
            try:
                background = load_background(source, config.width, config.height)
                rng = unit_rng(config.seed, STAGE, f"plane/{source.key}")
                usable.append(BackgroundEntry(source, find_plane(background, config.plane, rng)))
            except InputError as exc:
                skipped[source.key] = str(exc)
    if not usable:
        detail = "; ".join(f"{k}: {v}" for k, v in skipped.items())
        raise InputError(config.backgrounds[0], f"no usable background ({detail})")
    return usable, skipped


def base_hash(config: RenderConfig, objects: tuple[ModelEntry, ...],
              distractors: tuple[ModelEntry, ...], backgrounds: list[BackgroundEntry]) -> str:
    """Input hash of everything every scene depends on: options, version, the models'
    ``meta.json`` and the backgrounds' colour and depth bytes, the table planes."""
    payload = {
        "version": kgdata.__version__,
        "options": config.fingerprint(),
        "models": [[str(e.path), e.class_id] for e in (*objects, *distractors)],
        "backgrounds": [[b.source.key, b.plane.to_json()] for b in backgrounds],
    }
    files = [e.path / "meta.json" for e in (*objects, *distractors)]
    files += [path for b in backgrounds for path in (b.source.color, b.source.depth)]
    return input_hash(payload, files)


def run_render(config: RenderConfig, out_dir: Path, executor: Executor | None = None, *,
               strict: bool = False, on_start: Callable[[int], None] | None = None,
               on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Render ``config.frames`` frames into ``out_dir`` and write ``report.json``.

    The models (normalised by ``kgdata normalize``) and the backgrounds are the config's.

    Parameters
    ----------
    executor
        Where the scenes run (:mod:`kgdata.batch.executors`); default: the current one,
        else local processes on every CPU.
    strict
        Stop at the first failed scene (:class:`~kgdata.batch.runner.BatchAborted`).
    on_start
        Called with the number of scenes before they start (for progress bars).
    on_result
        Called with each scene's :class:`~kgdata.batch.units.UnitResult`.

    Returns
    -------
    The report (:func:`kgdata.render.report.render_report`).

    Raises
    ------
    InputError
        A model folder is missing or holds no normalised model, or no background is usable.
    """
    out_dir = Path(out_dir)
    refuse_if_running(out_dir)
    start = time.perf_counter()
    folders = resolve_models(config)
    objects, distractors = model_pool(folders, config)
    backgrounds, backgrounds_skipped = prepare_backgrounds(config)
    digest = base_hash(config, objects, distractors, backgrounds)
    count = math.ceil(config.frames / config.frames_per_scene)
    units = []
    for index in range(count):
        frames = tuple(range(min(config.frames_per_scene,
                                 config.frames - index * config.frames_per_scene)))
        scene_hash = input_hash({"inputs": digest, "scene": index, "frames": list(frames)})
        units.append((f"{index:05d}", SceneUnit(index, frames, tuple(backgrounds), objects,
                                                distractors, out_dir, config, scene_hash)))
    if on_start is not None:
        on_start(len(units))
    results = run_batch(render_scene, units, executor, strict=strict, on_result=on_result)
    report = render_report(results, config, time.perf_counter() - start, backgrounds_skipped,
                           len(objects), len(distractors))
    write_json(out_dir / "report.json", report)
    return report

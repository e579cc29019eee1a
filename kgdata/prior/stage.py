"""The prior stage's entry points: normalised instances -> KGM, mean-shape baseline and DPM per
category.

One work unit per category (:func:`kgdata.prior.category.build_category`,
:func:`~kgdata.prior.category.update_category`); then the cross-category files
(``mean_points_emb.npy``, ``priors.h5``) and the run report (``report.json``). Formats:
:mod:`kgdata.io.priors`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import kgdata
from kgdata.batch.executors import Executor
from kgdata.batch.runner import batch_report, run_batch
from kgdata.batch.units import UnitResult
from kgdata.config import PriorConfig
from kgdata.errors import InputError
from kgdata.io.atomic import write_json, write_npy
from kgdata.io.lock import refuse_if_running
from kgdata.io.priors import (
    list_categories,
    mean_points_emb,
    read_reference,
    spd_mean_points_emb,
    write_priors_h5,
)
from kgdata.prior.category import STAGE, PriorUnit, build_category, read_prior, update_category


def category_folders(models_dir: Path, categories: tuple[str, ...] | None = None,
                     ) -> dict[str, tuple[Path, ...]]:
    """Normalised instance folders by category (only ``categories`` when given)."""
    grouped: dict[str, list[Path]] = {}
    # every folder with a meta.json: an unreadable one fails its category, it is not dropped
    for folder in sorted(p.parent for p in Path(models_dir).glob("*/*/meta.json")
                         if not p.parent.name.startswith(".")):
        grouped.setdefault(folder.parent.name, []).append(folder)
    if categories is not None:
        unknown = sorted(set(categories) - set(grouped))
        if unknown:
            raise InputError(models_dir, f"no normalised instances of {', '.join(unknown)}")
        grouped = {c: grouped[c] for c in categories}
    return {c: tuple(grouped[c]) for c in sorted(grouped)}


def write_aggregates(out_dir: Path, config: PriorConfig) -> dict[str, Any]:
    """Write ``mean_points_emb.npy`` and ``priors.h5`` from every category under ``out_dir``."""
    priors = []
    for folder in list_categories(out_dir):
        try:
            priors.append(read_prior(folder))
        except InputError:
            continue  # its unit failed on the same file and the report says so
    priors = [p for p in priors if len(p.model) == config.points]
    fill = read_reference(Path(config.reference)) if config.reference else None
    if fill is not None and fill.shape[1] != config.points:
        fill = None
    stack, missing = mean_points_emb({p.category: p.model for p in priors}, config.points, fill)
    write_npy(out_dir / "mean_points_emb.npy", stack)
    spd_stack, _, mug_meta = spd_mean_points_emb({p.category: p.model for p in priors},
                                                 config.points, fill)
    write_npy(out_dir / "spd" / "mean_points_emb.npy", spd_stack)
    if mug_meta is not None:
        write_json(out_dir / "spd" / "mug_meta.json", mug_meta)
    else:
        (out_dir / "spd" / "mug_meta.json").unlink(missing_ok=True)
    write_priors_h5(out_dir / "priors.h5", priors, stack,
                    {"kgdata_version": kgdata.__version__,
                     "options": config.model_dump(mode="json")})
    return {"categories": [p.category for p in priors], "missing": missing,
            "missing_filled_from": "reference" if fill is not None and missing else
            ("zeros" if missing else None)}


def run_report(results: list[UnitResult], config: PriorConfig, source: Path, seconds: float,
               aggregates: dict[str, Any]) -> dict[str, Any]:
    """The run's ``report.json``."""
    return {**batch_report(STAGE, results, source, config, seconds),
            "summary": {r.key: r.info.get("summary") for r in results if r.status == "done"},
            "mean_points_emb": aggregates}


def _run(fn, units: list[tuple[str, PriorUnit]], out_dir: Path, config: PriorConfig,
         source: Path, executor: Executor | None, strict: bool, on_start, on_result,
         ) -> dict[str, Any]:
    if on_start is not None:
        on_start(len(units))
    start = time.perf_counter()
    results = run_batch(fn, units, executor, strict=strict, on_result=on_result)
    aggregates = write_aggregates(out_dir, config)
    report = run_report(results, config, source, time.perf_counter() - start, aggregates)
    write_json(out_dir / "report.json", report)
    return report


def run_prior(config: PriorConfig, models_dir: Path, out_dir: Path,
              executor: Executor | None = None, *, strict: bool = False,
              on_start: Callable[[int], None] | None = None,
              on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Build the priors of every category under ``models_dir`` into ``out_dir``.

    Parameters
    ----------
    models_dir
        Output of ``kgdata normalize``: ``<category>/<instance>/``.
    on_start, on_result
        Progress callbacks (number of categories; each :class:`UnitResult`).

    Returns
    -------
    The run report (also written to ``out_dir/report.json``); ``report["failed"]`` lists the
    categories that could not be built and why.

    Raises
    ------
    InputError
        ``models_dir`` holds no normalised instance (of the requested categories).
    """
    models_dir, out_dir = Path(models_dir), Path(out_dir)
    refuse_if_running(out_dir)
    folders = category_folders(models_dir, config.categories)
    if not folders:
        raise InputError(models_dir, "no normalised instances (run kgdata normalize first)")
    if config.reference:
        read_reference(Path(config.reference))  # fail before any work
    units = [(c, PriorUnit(c, f, out_dir, config)) for c, f in folders.items()]
    return _run(build_category, units, out_dir, config, models_dir, executor, strict,
                on_start, on_result)


def run_prior_update(models_dir: Path, priors_dir: Path, executor: Executor | None = None, *,
                     strict: bool = False, on_start: Callable[[int], None] | None = None,
                     on_result: Callable[[UnitResult], None] | None = None) -> dict[str, Any]:
    """Add the new instances under ``models_dir`` to the priors in ``priors_dir``.

    The config is the one the priors were built with (their ``report.json``), so the entry
    point takes none; ``priors_dir`` is both input and output folder. Every category of
    ``priors_dir`` keeps its model; the DPM's running statistics take the new instances'
    deltas, so the result equals a rebuild of the DPM with the same model. Categories without
    priors are not built (run ``kgdata prior`` for them).
    """
    priors_dir, models_dir = Path(priors_dir), Path(models_dir)
    built = [folder.name for folder in list_categories(priors_dir)]
    if not built:
        raise InputError(priors_dir, "no category priors to update (run kgdata prior first)")
    refuse_if_running(priors_dir)
    config = PriorConfig(**read_prior(priors_dir / built[0]).report["options"])
    folders = category_folders(models_dir)
    units = [(c, PriorUnit(c, folders[c], priors_dir, config)) for c in built if c in folders]
    return _run(update_category, units, priors_dir, config, models_dir, executor, strict,
                on_start, on_result)

"""The normalize stage's entry point: every instance of a source tree to canonical NOCS models.

One unit per instance (:func:`kgdata.normalize.instance.normalize_unit`); an instance whose
``meta.json`` records the current input hash is skipped. Writes ``report.json`` and the
``overview.png`` contact sheet of the models.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from kgdata.batch.executors import Executor
from kgdata.batch.runner import batch_report, run_batch
from kgdata.batch.units import UnitResult
from kgdata.config import NormalizeConfig
from kgdata.figures import models_overview
from kgdata.io.atomic import write_json
from kgdata.io.lock import refuse_if_running
from kgdata.mesh.load import discover_instances
from kgdata.normalize.instance import STAGE, NormalizeUnit, check_sources, normalize_unit


def run_normalize(config: NormalizeConfig, src: Path, out_dir: Path,
                  executor: Executor | None = None, *, strict: bool = False,
                  on_start: Callable[[int], None] | None = None,
                  on_result: Callable[[UnitResult], None] | None = None,
                  figure: bool = True) -> dict[str, Any]:
    """Normalise every instance under ``src`` into ``out_dir`` and write ``report.json``.

    Parameters
    ----------
    src
        See :func:`kgdata.mesh.load.discover_instances`.
    on_start
        Called with the number of instances before work starts (for progress bars).
    on_result
        Called with each :class:`UnitResult` as it completes.
    figure
        Also write ``overview.png`` (:func:`kgdata.figures.models_overview`).

    Returns
    -------
    The report: ``done``, ``skipped``, ``failed`` (key, path, reason), ``warnings`` per key,
    options, timings. ``report["failed"]`` is empty when everything succeeded.
    """
    src, out_dir = Path(src), Path(out_dir)
    refuse_if_running(out_dir)
    sources = discover_instances(src, config.category)
    check_sources(src, out_dir, sources)
    units = [(s.key, NormalizeUnit(s, out_dir, config)) for s in sources]
    if on_start is not None:
        on_start(len(units))
    start = time.perf_counter()
    results = run_batch(normalize_unit, units, executor, strict=strict, on_result=on_result)
    report = batch_report(STAGE, results, src, config, time.perf_counter() - start)
    write_json(out_dir / "report.json", report)
    if figure:
        models_overview(out_dir, out_dir / "overview.png")
    return report

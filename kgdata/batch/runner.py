"""Run a batch of independent work units and collect their results.

A unit either succeeds (``done`` or ``skipped`` when its outputs are already up to date) or
fails with a :class:`~kgdata.errors.KgdataError`; a failure is recorded and the batch goes on
(``strict=False``, the default) or stops at once (``strict=True``). Results are reported to a
callback as they complete, for progress bars, and returned sorted by unit key so that reports
do not depend on scheduling.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from kgdata.batch.executors import Executor, LocalExecutor, current_executor
from kgdata.batch.units import UnitResult
from kgdata.errors import KgdataError


class BatchAborted(KgdataError):
    """Raised in strict mode when a unit fails; carries that unit's result."""

    def __init__(self, result: UnitResult):
        self.result = result
        super().__init__(f"{result.key}: {result.reason}")


def run_batch(fn: Callable[[Any], UnitResult], units: Sequence[tuple[str, Any]],
              executor: Executor | None = None, strict: bool = False,
              on_result: Callable[[UnitResult], None] | None = None) -> list[UnitResult]:
    """Run ``fn`` on every unit and collect the results.

    Parameters
    ----------
    fn
        A picklable top-level function from a unit to its :class:`UnitResult`.
    units
        ``(key, unit)`` pairs.
    executor
        Where the units run; default: the one set by
        :func:`kgdata.batch.executors.use_executor` (a Dask cluster under ``kgdata run
        --dask-local``), else local processes on every CPU (``LocalExecutor(1)``: this process).
    strict
        Stop at the first failure and raise :class:`BatchAborted`.
    on_result
        Called in this process with each result as it arrives.

    Returns
    -------
    Results sorted by key.
    """
    executor = executor or current_executor() or LocalExecutor()
    results: list[UnitResult] = []
    stream = executor.map(fn, units)
    try:
        for result in stream:
            results.append(result)
            if on_result is not None:
                on_result(result)
            if strict and result.status == "failed":
                raise BatchAborted(result)
    finally:
        stream.close()  # cancels what is still queued
    return sorted(results, key=lambda r: r.key)


def failure_record(result: UnitResult) -> dict[str, Any]:
    """``{key, path, reason}`` of a failed unit, and its ``traceback`` when the error was
    unexpected (a bug report then has the whole story)."""
    record = {"key": result.key, "path": result.path, "reason": result.reason}
    if "traceback" in result.info:
        record["traceback"] = result.info["traceback"]
    return record


def batch_report(stage: str, results: list[UnitResult], source: Any, options: Any,
                 seconds: float) -> dict[str, Any]:
    """The common part of every stage's ``report.json``.

    Keys: ``stage``, ``source``, ``options`` (the config), ``kgdata_version``, ``counts``
    (done/skipped/failed), ``done`` and ``skipped`` (unit keys), ``failed`` ([{key, path,
    reason}]), ``warnings`` ({key: [...]}), ``seconds``, ``compile_seconds`` (the units' time
    compiling numba kernels, summed over workers: 0 once they are cached), ``timings`` ({key:
    {step: s}}) of the units that report them. Stages add their own keys.
    """
    from kgdata import __version__

    return {
        "stage": stage,
        "source": str(source),
        "options": options.model_dump(mode="json") if hasattr(options, "model_dump") else options,
        "kgdata_version": __version__,
        "counts": {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")},
        "done": [r.key for r in results if r.status == "done"],
        "skipped": [r.key for r in results if r.status == "skipped"],
        "failed": [failure_record(r) for r in results if r.status == "failed"],
        "warnings": {r.key: r.warnings for r in results if r.warnings},
        "seconds": round(seconds, 3),
        "compile_seconds": round(sum(r.compile_seconds for r in results), 3),
        "timings": {r.key: {k: round(v, 4) for k, v in r.info["timings"].items()}
                    for r in results if r.status == "done" and "timings" in r.info},
    }

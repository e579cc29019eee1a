"""Run a batch of independent work units and collect their results.

A unit either succeeds (``done`` or ``skipped`` when its outputs are already up to date) or
fails with a :class:`~kgdata.errors.KgdataError`; a failure is recorded and the batch goes on
(``strict=False``, the default) or stops at once (``strict=True``). Results are reported to a
callback as they complete, for progress bars, and returned sorted by unit key so that reports
do not depend on scheduling.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from kgdata.errors import KgdataError, PathError

Status = Literal["done", "skipped", "failed"]


@dataclass
class UnitResult:
    """Outcome of one work unit.

    Attributes
    ----------
    key
        The unit's key (e.g. ``"mug/ycb_025_mug"``).
    status
        ``done``, ``skipped`` or ``failed``.
    seconds
        Wall time the unit took in its worker.
    path
        For failures: the file at fault, when known.
    reason
        For failures: what went wrong.
    warnings
        Non-fatal problems the unit reported.
    info
        Stage-specific figures (timings per step, sizes).
    """

    key: str
    status: Status
    seconds: float = 0.0
    path: str | None = None
    reason: str | None = None
    warnings: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)


class BatchAborted(KgdataError):
    """Raised in strict mode when a unit fails; carries that unit's result."""

    def __init__(self, result: UnitResult):
        self.result = result
        super().__init__(f"{result.key}: {result.reason}")


def default_workers() -> int:
    """Worker processes used when none are asked for: the usable CPU count."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else os.cpu_count() or 1)


def run_unit(fn: Callable[[Any], UnitResult], key: str, unit: Any) -> UnitResult:
    """Run ``fn(unit)``, turning any exception into a failed result (never raises)."""
    start = time.perf_counter()
    try:
        result = fn(unit)
    except PathError as exc:  # bad input, or an output that cannot be written
        result = UnitResult(key, "failed", path=exc.path, reason=exc.reason)
    except KgdataError as exc:
        result = UnitResult(key, "failed", reason=str(exc))
    except Exception as exc:  # a bug or an unforeseen input: keep the batch alive, keep the trace
        result = UnitResult(key, "failed", reason=f"unexpected {type(exc).__name__}: {exc}",
                            info={"traceback": traceback.format_exc()})
    result.seconds = time.perf_counter() - start
    return result


def run_batch(fn: Callable[[Any], UnitResult], units: Sequence[tuple[str, Any]],
              workers: int | None = None, strict: bool = False,
              on_result: Callable[[UnitResult], None] | None = None) -> list[UnitResult]:
    """Run ``fn`` on every unit and collect the results.

    The units run on the executor set by :func:`kgdata.pipeline.executors.use_executor` (a Dask
    cluster under ``kgdata run --dask-local``), else on ``workers`` local processes.

    Parameters
    ----------
    fn
        A picklable top-level function from a unit to its :class:`UnitResult`.
    units
        ``(key, unit)`` pairs.
    workers
        Local processes to use; 1 runs in this process. Default: :func:`default_workers`.
    strict
        Stop at the first failure and raise :class:`BatchAborted`.
    on_result
        Called in this process with each result as it arrives.

    Returns
    -------
    Results sorted by key.
    """
    from kgdata.pipeline.executors import LocalExecutor, current_executor

    executor = current_executor() or LocalExecutor(workers)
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
    reason}]), ``warnings`` ({key: [...]}), ``seconds``, ``timings`` ({key: {step: s}}) of the
    units that report them. Stages add their own keys.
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
        "timings": {r.key: {k: round(v, 4) for k, v in r.info["timings"].items()}
                    for r in results if r.status == "done" and "timings" in r.info},
    }

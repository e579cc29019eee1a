"""A work unit's outcome and how one unit runs (in whatever process an executor picks)."""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from kgdata.compiled import compile_seconds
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
    compile_seconds
        Of ``seconds``, the time its worker spent compiling numba kernels (0 when they came
        from the cache: :mod:`kgdata.compiled`).
    """

    key: str
    status: Status
    seconds: float = 0.0
    path: str | None = None
    reason: str | None = None
    warnings: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    compile_seconds: float = 0.0


def run_unit(fn: Callable[[Any], UnitResult], key: str, unit: Any) -> UnitResult:
    """Run ``fn(unit)``, turning any exception into a failed result (never raises)."""
    start, compiled = time.perf_counter(), compile_seconds()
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
    result.compile_seconds = compile_seconds() - compiled
    return result

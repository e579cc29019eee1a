"""A unit's outcome (``kgdata.batch.units``): the time its worker spent compiling kernels."""

from __future__ import annotations

import numba
import numpy as np

from kgdata.batch.units import UnitResult, run_unit


def _compiles(unit: int) -> UnitResult:
    @numba.njit  # a new function, not cached: compiled on its first call
    def total(values):
        return values.sum()

    total(np.arange(unit))
    return UnitResult(str(unit), "done")


def _compiles_nothing(unit: int) -> UnitResult:
    return UnitResult(str(unit), "done")


def test_a_unit_that_compiles_a_kernel_reports_its_compile_time():
    result = run_unit(_compiles, "a", 3)
    assert result.status == "done"
    assert 0.0 < result.compile_seconds <= result.seconds


def test_a_unit_that_compiles_nothing_reports_none():
    run_unit(_compiles, "warm", 3)  # numba itself set up
    assert run_unit(_compiles_nothing, "b", 3).compile_seconds == 0.0

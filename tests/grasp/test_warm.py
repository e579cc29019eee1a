"""The warm-up of the grasp kernels (``python -m kgdata.grasp.warm``): a later process loads
what it compiled from numba's on-disk cache and compiles nothing."""

from __future__ import annotations

from tests.conftest import warm_up_in_a_new_process


def test_a_second_process_compiles_nothing():
    warm_up_in_a_new_process("kgdata.grasp.warm")  # compiles what the cache lacks
    assert warm_up_in_a_new_process("kgdata.grasp.warm") == 0.0

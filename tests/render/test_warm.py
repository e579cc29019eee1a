"""The warm-up of the render kernels (``python -m kgdata.render.warm``): a later process loads
what it compiled from numba's on-disk cache and compiles nothing."""

from __future__ import annotations

from tests.conftest import warm_up_in_a_new_process


def test_a_second_process_compiles_nothing():
    warm_up_in_a_new_process("kgdata.render.warm")  # compiles what the cache lacks
    assert warm_up_in_a_new_process("kgdata.render.warm") == 0.0

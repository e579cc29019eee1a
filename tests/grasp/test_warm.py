"""The warm-up of the grasp kernels (``kgdata.grasp.warm``): what it compiles stays cached."""

from __future__ import annotations

from kgdata.grasp.warm import warm


def test_a_second_warm_up_compiles_nothing():
    warm()  # compiles what the cache lacks (nothing after .ci/setup)
    assert warm() == 0.0

"""The warm-up of the render kernels (``python -m kgdata.render.warm``): a later process loads
what it compiled from numba's on-disk cache and compiles nothing."""

from __future__ import annotations

import re
import subprocess
import sys


def warm_up_in_a_new_process() -> float:
    result = subprocess.run([sys.executable, "-m", "kgdata.render.warm"], capture_output=True,
                            text=True, timeout=600, check=True)
    return float(re.search(r"([\d.]+) s compiling", result.stderr).group(1))


def test_a_second_process_compiles_nothing():
    warm_up_in_a_new_process()  # compiles what the cache lacks (nothing after .ci/setup)
    assert warm_up_in_a_new_process() == 0.0

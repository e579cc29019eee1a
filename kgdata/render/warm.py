"""Compile the render stage's shading kernel into numba's on-disk cache (:mod:`kgdata.compiled`),
so no later process pays for it: ``python -m kgdata.render.warm`` (``bash .ci/setup`` runs it).

:func:`~kgdata.render.shading.shade` is run once on a 2 x 2 window. It hands its kernel
contiguous float32 arrays and the ids as the instance pass gives them (uint8), whatever it is
given, so this one call caches the signature every frame uses. A second run loads it from the
cache and compiles nothing.
"""

from __future__ import annotations

import numpy as np

from kgdata.compiled import compile_seconds, warm_up
from kgdata.render.camera import Intrinsics, pixel_rays
from kgdata.render.shading import Lighting, shade


def warm() -> float:
    """Shade a 2 x 2 window once; returns the seconds spent compiling (0.0 when cached)."""
    compiled = compile_seconds()
    ids = np.array([[1, 0], [0, 1]], np.uint8)
    normals = np.full((2, 2, 4), 255, np.uint8)
    normals[..., :3] = (128, 255, 128)  # +y, opaque
    sun = (np.array([0.0, 1.0, 0.0]), 1.0, np.ones(3))
    lighting = Lighting(0.5, sun, [(np.zeros(3), 0.1, np.ones(3))], up=np.array([0.0, -1.0, 0.0]),
                        ground=0.3, knee=0.8)
    shade(normals, normals.copy(), ids, np.full((2, 2), 0.5, np.float32), np.eye(3)[None],
          np.ones((1, 3)), np.array([0.5]), np.array([0.0]), lighting,
          pixel_rays(Intrinsics(2.0, 2.0, 0.5, 0.5, 2, 2)), np.ones((2, 2), np.float32),
          np.ones((2, 2), np.float32))
    return compile_seconds() - compiled


if __name__ == "__main__":
    warm_up("render kernels", warm)

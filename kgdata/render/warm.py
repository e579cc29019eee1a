"""Compile the render stage's kernels into numba's on-disk cache (:mod:`kgdata.compiled`), so no
later process pays for them: ``python -m kgdata.render.warm`` (``bash .ci/setup`` runs it).

Run once each: :func:`~kgdata.render.shading.coverage_fill`,
:func:`~kgdata.render.shading.shade` and :mod:`kgdata.render.composite`'s
:func:`~kgdata.render.composite.composite`, :func:`~kgdata.render.composite.darkened` and
:func:`~kgdata.render.composite.nocs_map` on a 2 x 2 window;
:func:`~kgdata.render.shadows.receiver_shadow` on a 2 x 2 image's receivers under a 2 x 2
shadow map (through :func:`~kgdata.render.shadows.visibility`);
:func:`~kgdata.render.contact.table_occlusion` on a triangle's foot;
:func:`~kgdata.render.sensor.apply_sensor` (blurred and noisy) on an 8 x 8 image;
:func:`~kgdata.render.shading.table_irradiance`; and :mod:`kgdata.io.png`'s kernels, through
:func:`~kgdata.io.nocs.encode_png` (``photo``) of a 2 x 2 (H, W, 3) uint8 image. Each hands
its kernels contiguous arrays of the dtypes a frame has (float32, and the ids as the instance
pass gives them, uint8; the shading kernels' inputs read-only), whatever it is given, so these
calls cache the signatures every frame uses. A second run loads them from the cache and
compiles nothing.
"""

from __future__ import annotations

import numpy as np

from kgdata.compiled import compile_seconds, warm_up
from kgdata.config import SensorConfig
from kgdata.io.nocs import encode_png
from kgdata.render.background import Plane
from kgdata.render.camera import Intrinsics, pixel_rays
from kgdata.render.composite import composite, darkened, nocs_map
from kgdata.render.contact import Footprint, table_occlusion
from kgdata.render.sensor import apply_sensor
from kgdata.render.shading import Lighting, coverage_fill, shade, table_irradiance
from kgdata.render.shadows import ShadowMap, receiver_shadow, tile_receivers


def warm() -> float:
    """Fill, shade, composite, darken and map a 2 x 2 window, shadow and occlude a point, apply
    the sensor look to an 8 x 8 image, light a table and write a photo PNG once; returns the
    seconds spent compiling (0.0 when cached)."""
    compiled = compile_seconds()
    ids = np.array([[1, 0], [0, 1]], np.uint8)
    normals = np.full((2, 2, 4), 255, np.uint8)
    normals[..., :3] = (128, 255, 128)  # +y, opaque
    sun = (np.array([0.0, 1.0, 0.0]), 1.0, np.ones(3))
    lighting = Lighting(0.5, sun, [(np.zeros(3), 0.1, np.ones(3))], up=np.array([0.0, -1.0, 0.0]),
                        ground=0.3, knee=0.8)
    depth = np.full((2, 2), 0.5, np.float32)
    intrinsics = Intrinsics(2.0, 2.0, 0.5, 0.5, 2, 2)
    coverage_fill(ids, depth, normals[..., 3])
    shaded = shade(normals, normals.copy(), ids, depth, np.eye(3)[None], np.ones((1, 3)),
                   np.array([0.5]), np.array([0.0]), lighting, pixel_rays(intrinsics),
                   np.ones((2, 2), np.float32), np.ones((2, 2), np.float32))
    composite(normals[..., :3].copy(), depth, shaded, normals[..., 3], ids, depth, ids, depth)
    nocs_map(ids, depth, [np.eye(4)], intrinsics)
    darkened(normals[..., :3].copy(), (0, 0, 2, 2), depth, 0.9)
    receivers = tile_receivers(np.arange(4), np.tile([0.0, 0.0, 1.0], (4, 1)), (2, 2))
    receiver_shadow(receivers, ShadowMap(np.full((2, 2), 0.5, np.float32), np.eye(4),
                                         np.ones(2)), 0.01)
    table_occlusion(np.zeros((1, 2)), Footprint(np.array([[0.0, 0.0], [0.01, 0.0], [0.0, 0.01]]),
                                                0.005, 0.02))
    table_irradiance(lighting, Plane((0.0, -1.0, 0.0), 0.5))
    region = np.zeros((8, 8), bool)
    region[3:5, 3:5] = True
    apply_sensor(np.full((8, 8, 3), 128, np.uint8), region,
                 SensorConfig(blur="draw", blur_px=(1.0, 1.0)), 1.0, np.random.default_rng(0))
    encode_png(normals[..., :3].copy(), photo=True)  # C-contiguous, as a frame's colour is
    return compile_seconds() - compiled


if __name__ == "__main__":
    warm_up("render kernels", warm)

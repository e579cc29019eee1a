"""``kgdata.render.shading``: light colour read from the bright surfaces, matched ambient light
with the table's bounce, metals reflecting the ambient light."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.config import LightConfig
from kgdata.render.background import Plane


def test_light_colour_is_read_from_the_bright_surfaces_not_the_table():
    """A green table with a few white and grey objects under a warm light: the balance is the
    light's (the objects'), not the table's."""
    from kgdata.color import LUMA, to_linear
    from kgdata.render.shading import table_statistics

    light = np.array([1.08, 1.0, 0.88])
    image = np.zeros((240, 320, 3))
    image[:] = np.array([40, 110, 90]) * light  # the cloth
    image[40:80, 40:100] = 200 * light  # a white box
    image[150:200, 200:260] = 150 * light  # a grey one
    image[10:14, 10:14] = 255  # a clipped highlight
    table = np.ones((240, 320), bool)
    table[40:80, 40:100] = table[150:200, 200:260] = False
    luminance, balance, _ = table_statistics(np.round(image).astype(np.uint8), table)
    cloth = np.round(np.array([40, 110, 90]) * light) / 255
    assert luminance == pytest.approx(float(to_linear(cloth) @ LUMA), abs=1e-3)  # + highlight
    assert np.allclose(balance, light / light.mean(), atol=0.01)


def test_matched_ambient_light_comes_from_above_with_the_tables_bounce():
    """Matched lights: the table top shows the background's table luminance for the drawn
    table albedo, which is the ambient light's bounce from below: a side gets the mean of sky
    and bounce, an underside the bounce only, the table itself the whole ambient level."""
    from kgdata.color import to_linear
    from kgdata.render.shading import (
        Lighting,
        TableStatistics,
        irradiance,
        random_lighting,
        table_irradiance,
    )

    normal = np.array([0.0, -0.6, -0.8])
    plane = Plane(tuple(normal), 0.7)
    config = LightConfig(table_albedo=(0.4, 0.4))
    lighting = random_lighting(np.random.default_rng(4), plane, config,
                               TableStatistics(0.07, np.ones(3)))
    assert np.allclose(lighting.up, normal)
    assert lighting.ground == pytest.approx(float(to_linear(np.float64(0.4))))
    on_table, _ = table_irradiance(lighting, plane)
    assert lighting.ground * on_table == pytest.approx(0.07)
    ambient_only = Lighting(lighting.ambient, (lighting.sun[0], 0.0, np.ones(3)), [],
                            lighting.up, lighting.ground)
    point = -plane.offset * normal
    side = np.cross(normal, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    top, flank, under = (irradiance(ambient_only, point, n)[0] for n in (normal, side, -normal))
    assert top == pytest.approx(lighting.ambient)
    assert flank == pytest.approx(lighting.ambient * (1 + lighting.ground) / 2)
    assert under == pytest.approx(lighting.ambient * lighting.ground)
    uniform = random_lighting(np.random.default_rng(4), plane, config)
    assert irradiance(Lighting(uniform.ambient, (normal, 0.0, np.ones(3)), []), point,
                      -normal)[0] == pytest.approx(uniform.ambient)


def test_metals_reflect_the_ambient_light_they_do_not_scatter():
    """Ambient light only: a dielectric scatters ``ambient(n)``; a metal keeps a fifth of that
    and reflects the rest of its share as ``ambient(r)`` along the mirror direction, so a metal
    top facing the camera half-on is about as bright as the dielectric, not a dark grey."""
    from kgdata.color import to_display, to_linear
    from kgdata.render.shading import Lighting, shade

    up, ground, ambient = np.array([0.0, -0.6, -0.8]), 0.3, 0.7
    normals = np.array([up, [0.0, 0.6, -0.8], [0.8, 0.0, -0.6]])
    rgba = np.zeros((1, 3, 4), np.uint8)
    rgba[0, :, :3] = np.round((normals + 1.0) * 127.5)
    rgba[0, :, 3] = 255
    decoded = rgba[0, :, :3] * (2.0 / 255.0) - 1.0
    decoded /= np.linalg.norm(decoded, axis=1, keepdims=True)
    albedo = np.zeros((1, 3, 4), np.uint8)
    albedo[..., :3], albedo[..., 3] = (200, 120, 60), 255
    rays = np.zeros((1, 3, 3), np.float32)
    rays[..., 2] = 1.0  # every pixel looks along the optical axis: v = (0, 0, -1)
    lighting = Lighting(ambient, (np.array([0.0, 1.0, 0.0]), 0.0, np.ones(3)), [], up, ground)

    def sky(direction):
        facing = direction @ up
        return ambient * ((1.0 + facing) + ground * (1.0 - facing)) / 2.0

    base = to_linear(np.array([200, 120, 60]) / 255.0)
    view = np.array([0.0, 0.0, -1.0])
    for metallic in (0.0, 1.0):
        out = shade(rgba, albedo, np.ones((1, 3), np.uint8), np.ones((1, 3), np.float32),
                    np.eye(3)[None], np.ones((1, 3)), np.array([1.0]), np.array([metallic]),
                    lighting, rays)
        for pixel, n in enumerate(decoded):
            mirror = 2.0 * (n @ view) * n - view
            expected = base * ((1.0 - 0.8 * metallic) * sky(n) + 0.8 * metallic * sky(mirror))
            assert np.allclose(out[0, pixel], to_display(expected), atol=2e-3), (metallic, pixel)
        if metallic == 1.0:
            top = out[0, 0] @ [0.2126, 0.7152, 0.0722]
        else:
            dielectric_top = out[0, 0] @ [0.2126, 0.7152, 0.0722]
    assert top > 0.9 * dielectric_top


def test_tone_curve_leaves_the_identity_at_the_knee_and_never_reaches_white():
    """Identity up to the knee, slope 1 there, rising below 1 for any finite level; a knee of
    1 clips."""
    from kgdata.render.shading import tone_curve

    knee = np.float32(0.7)
    assert tone_curve(np.float32(0.5), knee) == np.float32(0.5)
    levels = np.linspace(0.7, 20.0, 200, dtype=np.float32)
    out = np.array([tone_curve(v, knee) for v in levels])
    assert (np.diff(out) > 0).all() and out.max() < 1.0
    assert (tone_curve(np.float32(0.701), knee) - knee) / 0.001 == pytest.approx(1.0, abs=0.02)
    assert tone_curve(np.float32(3.0), np.float32(1.0)) == 1.0


def test_a_white_object_under_a_bright_light_keeps_its_shading_gradient():
    """A white sphere's lit half under a light three times brighter than white: clipped, the
    lit half is one flat 255; with the shoulder every step of the normal's angle shows and no
    pixel reaches 250."""
    from kgdata.render.shading import Lighting, shade

    angles = np.linspace(0.0, 1.2, 40)
    normals = np.stack([np.sin(angles), np.zeros_like(angles), -np.cos(angles)], axis=1)
    rgba = np.zeros((1, 40, 4), np.uint8)
    rgba[0, :, :3] = np.round((normals + 1.0) * 127.5)
    rgba[0, :, 3] = 255
    albedo = np.full((1, 40, 4), 255, np.uint8)
    rays = np.zeros((1, 40, 3), np.float32)
    rays[..., 2] = 1.0
    args = (rgba, albedo, np.ones((1, 40), np.uint8),
            np.full((1, 40), 0.6, np.float32), np.eye(3)[None], np.ones((1, 3)),
            np.array([1.0]), np.array([0.0]))
    sun = (np.array([0.0, 0.0, 1.0]), 3.0, np.ones(3))
    clipped = shade(*args, Lighting(0.2, sun, []), rays)[0, :, 0]
    rolled = shade(*args, Lighting(0.2, sun, [], knee=0.6), rays)[0, :, 0]
    assert (np.round(clipped * 255) >= 250).mean() > 0.8
    assert rolled.max() * 255 < 250 and (np.diff(rolled) < 0).all()


def test_matched_light_puts_a_white_surface_at_the_frames_white_level():
    """A bright table (luminance 0.3) in a frame whose brightest surfaces reach only 0.45: the
    drawn table albedo is raised so a white surface lit as the table comes out at 0.45."""
    from kgdata.render.shading import TableStatistics, random_lighting, table_irradiance

    normal = np.array([0.0, -0.6, -0.8])
    plane = Plane(tuple(normal), 0.7)
    config = LightConfig(table_albedo=(0.3, 0.3), white_albedo=0.8)
    lighting = random_lighting(np.random.default_rng(1), plane, config,
                               TableStatistics(0.3, np.ones(3), 0.45))
    total, _ = table_irradiance(lighting, plane)
    assert 0.8 * total == pytest.approx(0.45, rel=1e-6)
    assert lighting.knee == pytest.approx(config.knee * 0.45)
    assert random_lighting(np.random.default_rng(1), plane,
                           LightConfig(tone="clip")).knee == 1.0


def test_coverage_fill_is_the_3x3_dilation_of_the_instance_pass():
    """On the covered pixels without an object, the largest index and the nearest object depth
    of the 3x3 neighbourhood (the image's border clips it); elsewhere the inputs unchanged. Fed
    views, as a frame does (a box of the passes, the coverage channel of the RGBA pass)."""
    import cv2

    from kgdata.render.shading import coverage_fill

    rng = np.random.default_rng(2)
    frame_ids = np.where(rng.random((40, 50)) < 0.2, rng.integers(1, 4, (40, 50)), 0)
    frame_ids = frame_ids.astype(np.uint8)
    frame_depth = rng.uniform(0.3, 1.5, (40, 50)).astype(np.float32)
    rgba = rng.integers(0, 256, (30, 40, 4), dtype=np.uint8)
    rgba[rng.random((30, 40)) < 0.3, 3] = 0
    ids, depth, alpha = frame_ids[5:35, 4:44], frame_depth[5:35, 4:44], rgba[..., 3]
    got_ids, got_depth = coverage_fill(ids, depth, alpha)

    edge = (ids == 0) & (alpha > 0)
    kernel = np.ones((3, 3), np.uint8)
    expected_ids = np.where(edge, cv2.dilate(ids, kernel), ids)
    nearest = -cv2.dilate(np.where(ids > 0, -depth, -np.inf).astype(np.float32), kernel)
    expected_depth = np.where(edge & np.isfinite(nearest), nearest, depth)
    assert got_ids.dtype == np.uint8 and got_depth.dtype == np.float32
    assert np.array_equal(got_ids, expected_ids) and np.array_equal(got_depth, expected_depth)
    assert edge.sum() > 100 and (got_ids[edge] > 0).mean() > 0.3  # the test has edges to fill


def test_the_kernels_get_one_signature_whatever_arrays_a_frame_passes():
    """Read-only passes (the camera's rays) and writable windows of them reach the kernels
    alike, so the signature render.warm caches is the one every frame uses."""
    from kgdata.render import shading
    from kgdata.render.camera import Intrinsics, pixel_rays

    rays = pixel_rays(Intrinsics(4.0, 4.0, 2.0, 2.0, 4, 4))
    window = (slice(1, 3), slice(1, 3))
    ids = np.ones((4, 4), np.uint8)
    normals = np.full((4, 4, 4), 255, np.uint8)
    depth = np.full((4, 4), 0.5, np.float32)
    sun = (np.array([0.0, 1.0, 0.0]), 1.0, np.ones(3))
    for box in ((slice(None), slice(None)), window):
        fill_ids, fill_depth = shading.coverage_fill(ids[box], depth[box], normals[box][..., 3])
        shading.shade(normals[box], normals[box], fill_ids, fill_depth, np.eye(3)[None],
                      np.ones((1, 3)), np.array([0.5]), np.array([0.0]),
                      shading.Lighting(0.5, sun, []), rays[box])
    assert not rays.flags.writeable  # the premise: a window of them is a writable copy
    assert len(shading._shade_pixels.signatures) == 1
    assert len(shading._fill_edges.signatures) == 1

"""``kgdata.render.shadows``: a cube's shadow matches the analytic polygon; visibility equals
sampling every ray (of all the points or of some)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh

from kgdata.config import LightConfig, PlaneConfig, RenderConfig
from kgdata.render.background import Background, Plane, support_region
from kgdata.render.camera import Intrinsics
from tests.render_fixtures import QUIET

# --- shadows ---------------------------------------------------------------------------------

def test_cube_shadow_matches_the_analytic_polygon():
    from kgdata.geometry import transform_points
    from kgdata.mesh.appearance import Appearance, Material
    from kgdata.render.frame import SceneObject, shade_and_composite
    from kgdata.render.placement import object_spec, upright_pose
    from kgdata.render.pool import ModelEntry, background_look, worker_renderer
    from kgdata.render.shading import Lighting

    k = Intrinsics(577.5, 577.5, 319.5, 239.5, 640, 480)
    # a table 0.7 m from the camera centre, seen 50 degrees from its normal
    tilt = np.radians(50)
    normal = np.array([0.0, -np.sin(tilt), -np.cos(tilt)])
    plane = Plane(tuple(normal), 0.7)
    v, u = np.mgrid[0:480, 0:640]
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones((480, 640))], -1)
    depth = (-plane.offset / (rays @ normal)).astype(np.float32)  # ray-plane hit z
    depth[depth < 0] = 0
    color = np.full((480, 640, 3), 160, np.uint8)
    background = Background("synthetic", color, depth, k)
    support = support_region(background, plane, PlaneConfig())
    cube = trimesh.creation.box((1 / np.sqrt(3),) * 3)
    spec = object_spec(cube, 0.12 * np.sqrt(3))  # a 0.12 m cube
    side = cube.extents[0] * spec.scale
    centre = np.array([0.0, 0.0, -plane.offset / normal[2]])  # where the optical axis hits
    pose = upright_pose(support, centre, 0.3, spec.bottom)
    appearance = Appearance([Material("grey", np.array([0.5, 0.5, 0.5, 1.0]))],
                            np.zeros(len(cube.faces), np.int32))
    obj = SceneObject(ModelEntry(Path("."), "can", 4, "cube"), spec, cube.extents, None,
                      appearance, 0.9, 0.0, "cube")
    renderer = worker_renderer(640, 480)
    renderer.set_intrinsics(k)
    renderer.set_objects([spec.mesh], [appearance])
    renderer.set_pose(0, pose)
    ids, obj_depth = renderer.render_instances()
    # the sun travels down onto the table and sideways
    sun = -normal + np.array([1.2, 0.0, 0.3])
    sun /= np.linalg.norm(sun)
    lighting = Lighting(0.3, (sun, 0.7, np.ones(3)), [])
    look = background_look(background, support, 0.01)  # the lights are given: only its points count

    def run(shadows: bool):
        config = RenderConfig(models=[Path(".")], backgrounds=[Path(".")], shadows=shadows,
                              sensor=QUIET, lights=LightConfig(sun_radius_deg=0.3))
        timings = {"passes": 0.0, "composite": 0.0}
        return shade_and_composite(renderer, background, support, [obj], [pose], ids,
                                   obj_depth, lighting, np.ones((1, 3)), config, look,
                                   np.random.default_rng(0), timings)

    lit, shadowed = run(False), run(True)
    assert np.array_equal(lit.ids, shadowed.ids)
    assert np.array_equal(lit.composed_depth, shadowed.composed_depth)
    on = shadowed.ids > 0
    # analytic shadow: cube corners projected along the sun onto the plane, convex hull
    half = side / 2
    corners = np.array([[x, y, z] for x in (-half, half) for y in (spec.bottom, spec.bottom + side)
                        for z in (-half, half)])
    world = transform_points(pose, corners)
    heights = world @ normal + plane.offset
    on_plane = world - np.outer(heights / (sun @ normal), sun)
    pixels = np.column_stack([k.fx * on_plane[:, 0] / on_plane[:, 2] + k.cx,
                              k.fy * on_plane[:, 1] / on_plane[:, 2] + k.cy])
    hull = cv2.convexHull(np.round(pixels * 16).astype(np.int32))
    polygon = np.zeros((480, 640), np.uint8)
    cv2.fillConvexPoly(polygon, hull, 1, lineType=cv2.LINE_8, shift=4)
    expected = polygon.astype(bool) & ~on
    darker = (~on) & (shadowed.color.astype(int).sum(2) < lit.color.astype(int).sum(2) - 6)
    iou = (expected & darker).sum() / (expected | darker).sum()
    far = ~cv2.dilate(polygon, np.ones((5, 5), np.uint8)).astype(bool)
    print(f"\nshadow IoU {iou:.3f} over {expected.sum()} px; darkened outside: "
          f"{(darker & far).sum()} px")
    assert expected.sum() > 1000
    assert iou >= 0.9
    assert (darker & far).sum() == 0
    # untouched background away from the shadow
    assert np.array_equal(shadowed.color[far & ~on], lit.color[far & ~on])


def test_shadow_visibility_equals_sampling_every_ray():
    """:func:`visibility` against its definition: per point, the share of the disk pattern's
    rays (penumbra radius from the blocker distance) that reach the light, every ray sampled."""
    from kgdata.render.shadows import ShadowMap, disk_pattern, light_texels, visibility

    rng = np.random.default_rng(7)
    depth = np.zeros((60, 80), np.float32)
    for r0, c0, h, w, d in [(10, 12, 18, 20, 0.30), (30, 40, 14, 25, 0.45), (20, 60, 6, 6, 0.2)]:
        depth[r0:r0 + h, c0:c0 + w] = d
    shadow = ShadowMap(depth, np.eye(4), np.array([0.4, 0.3]))
    points = np.column_stack([rng.uniform(-0.4, 0.4, 20000), rng.uniform(-0.3, 0.3, 20000),
                              rng.uniform(0.1, 0.9, 20000)]).astype(np.float32)
    for radius_rad in (0.0, np.radians(1.5), np.radians(6.0)):
        got = visibility(points, shadow, radius_rad)
        texel, bias = shadow.texel, 2.0 * shadow.texel + 0.003
        row, col = light_texels(points, shadow)
        occupied = np.where(depth > 0, depth, np.inf)
        expected = np.ones(len(points), np.float32)
        reach = int(np.clip(np.ceil(0.5 * np.tan(radius_rad) / texel), 1, 24))
        for i in range(len(points)):
            r, c, t = int(np.round(row[i])), int(np.round(col[i])), points[i, 2]
            if not (0 <= r < 60 and 0 <= c < 80):
                continue
            around = occupied[max(r - reach, 0):r + reach + 1, max(c - reach, 0):c + reach + 1]
            if not (around.min() < t - bias):
                continue  # no blocker near enough: lit (as the function defines it)
            radius = max((t - around.min()) * np.tan(radius_rad), 0.5 * texel) / texel
            hits = 0
            for dx, dy in disk_pattern():
                rr, cc = int(np.round(row[i] + radius * dy)), int(np.round(col[i] + radius * dx))
                hits += 0 <= rr < 60 and 0 <= cc < 80 and occupied[rr, cc] < t - bias
            expected[i] = 1.0 - hits / len(disk_pattern())
        assert np.allclose(got, expected, atol=1e-6), radius_rad
        some = rng.choice(len(points), 500, replace=False)
        np.testing.assert_array_equal(visibility(points, shadow, radius_rad, index=some),
                                      got[some])
        assert 0 < (got == 0).sum() and 0 < ((got > 0) & (got < 1)).sum()


def test_receiver_shadow_is_visibility_of_every_receiver():
    """:func:`receiver_shadow` on tiled receivers (an image's pixels, some without depth)
    gives each receiver it returns its :func:`visibility`, every receiver once; the ones it
    leaves out see the whole sun."""
    from kgdata.render.shadows import ShadowMap, receiver_shadow, tile_receivers, visibility

    rng = np.random.default_rng(5)
    depth = np.zeros((60, 80), np.float32)
    depth[10:28, 12:32], depth[30:44, 40:65] = 0.30, 0.45
    shadow = ShadowMap(depth, np.eye(4), np.array([0.4, 0.3]))
    h, w = 90, 120  # the image: a table under the map, its rows and columns along y and x
    rows, cols = np.mgrid[0:h, 0:w]
    points = np.column_stack([cols.ravel() / w * 0.8 - 0.4, rows.ravel() / h * 0.6 - 0.3,
                              0.6 + 0.1 * rng.random(h * w)]).astype(np.float32)
    pixels = np.flatnonzero(rng.random(h * w) < 0.9)
    receivers = tile_receivers(pixels, points[pixels], (h, w))
    np.testing.assert_array_equal(np.sort(receivers.pixels), pixels)
    for radius_rad in (0.0, np.radians(1.5)):
        chosen, values = receiver_shadow(receivers, shadow, radius_rad)
        assert len(np.unique(chosen)) == len(chosen) < len(pixels)
        every = visibility(receivers.points, shadow, radius_rad)
        np.testing.assert_array_equal(values, every[chosen])
        left_out = np.ones(len(pixels), bool)
        left_out[chosen] = False
        assert (every[left_out] == 1.0).all() and (values < 1.0).any()

"""``kgdata.render.renderer``: the depth of a plane at a known distance, and texture mapping
against pyrender's own textured pipeline (real data)."""

from __future__ import annotations

import functools
import os

import cv2
import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.io.models import read_model
from kgdata.normalize.stage import run_normalize
from kgdata.render.camera import Intrinsics

# --- against pyrender's own textured pipeline (real data) --------------------------------------

@functools.lru_cache(maxsize=1)
def reference_renderer():
    """One plain pyrender renderer for the reference images (kept: deleting an EGL context
    while kgdata's renderer lives leaves no current context)."""
    import pyrender

    return pyrender.OffscreenRenderer(640, 480)


@pytest.mark.real
@pytest.mark.parametrize(("instance", "file"), [("mug/ycb_025_mug", "textured.obj")])
def test_texture_mapping_matches_pyrender(test_data, tmp_path, instance, file):
    import pyrender

    from kgdata.render.camera import pixel_rays
    from kgdata.render.pool import worker_renderer
    from kgdata.render.renderer import opengl_camera_pose
    from kgdata.render.shading import Lighting, shade

    category, name = instance.split("/")
    raw = tmp_path / "raw" / category
    raw.mkdir(parents=True)
    os.symlink(test_data / "meshes" / category / name, raw / name)
    run_normalize(NormalizeConfig(), tmp_path / "raw", tmp_path / "models", LocalExecutor(1),
                      figure=False)
    record = read_model(tmp_path / "models" / category / name)
    assert record.meta["appearance"]["kind"] == "texture"
    scale = record.metric_diagonal
    metric = record.mesh()
    metric.vertices = metric.vertices * scale
    k = Intrinsics(577.5, 577.5, 319.5, 239.5, 640, 480)
    pose = trimesh.transformations.rotation_matrix(np.radians(-35), [1, 0, 0]) @ \
        trimesh.transformations.rotation_matrix(np.radians(40), [0, 1, 0])
    pose[:3, 3] = [0.0, 0.0, 0.45]
    renderer = worker_renderer(640, 480)
    renderer.set_intrinsics(k)
    renderer.set_objects([metric], [record.appearance()])
    renderer.set_pose(0, pose)
    ids, depth = renderer.render_instances()
    flat = Lighting(1.0, (np.array([0.0, 1.0, 0.0]), 0.0, np.ones(3)), [])
    ours = shade(renderer.render_normals(), renderer.render_albedo(), ids, depth,
                 pose[None, :3, :3], np.ones((1, 3)), np.array([1.0]), np.array([0.0]), flat,
                 pixel_rays(k))
    # pyrender on the source file, as trimesh loads it, at the same pose
    source = trimesh.load(test_data / "meshes" / category / name / file, process=False)
    raw_pose = pose @ np.diag([scale] * 3 + [1.0]) @ np.array(record.meta["raw_to_nocs"])
    scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1.0] * 3)
    scene.add(pyrender.IntrinsicsCamera(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, 0.05, 20.0),
              pose=opengl_camera_pose(np.eye(4)))
    scene.add(pyrender.Mesh.from_trimesh(source), pose=raw_pose)
    theirs, _ = reference_renderer().render(scene, flags=pyrender.RenderFlags.FLAT)
    inside = cv2.erode((ids > 0).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    # normalize moves albedo outside the range real materials have into it (linear luminance
    # within the recorded bounds, chromaticity kept): the source's texels moved the same way
    bounds = record.meta["appearance"]["albedo_clamp"]["bounds"]
    encoded = theirs[..., :3] / 255.0
    linear = np.where(encoded <= 0.04045, encoded / 12.92, ((encoded + 0.055) / 1.055) ** 2.4)
    luminance = linear @ np.array([0.2126, 0.7152, 0.0722])
    linear *= (np.clip(luminance, *bounds) / np.maximum(luminance, 1e-9))[..., None]
    theirs = np.where(linear <= 0.0031308, 12.92 * linear,
                      1.055 * np.abs(linear) ** (1 / 2.4) - 0.055) * 255.0
    error = ours[inside] * 255.0 - theirs[inside].astype(float)
    psnr = 10 * np.log10(255.0**2 / np.mean(error**2))
    print(f"\n{instance}: PSNR {psnr:.1f} dB over {inside.sum()} px")
    assert inside.sum() > 5000
    assert psnr >= 30.0


def test_depth_of_a_plane_at_known_distance():
    from kgdata.render.pool import worker_renderer

    k = Intrinsics(577.5, 577.5, 319.5, 239.5, 640, 480)
    renderer = worker_renderer(640, 480)
    renderer.set_intrinsics(k)
    # a 2 m square tilted 20 degrees about x, its centre 0.8 m in front of the camera
    square = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2],
                                                                                [0, 2, 3]])
    pose = trimesh.transformations.rotation_matrix(np.radians(20), [1, 0, 0])
    pose[:3, 3] = [0.0, 0.0, 0.8]
    renderer.set_objects([square])
    renderer.set_pose(0, pose)
    ids, depth = renderer.render_instances()
    normal, point = pose[:3, 2], pose[:3, 3]
    v, u = np.mgrid[0:480, 0:640]
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], -1)
    expected = (normal @ point) / (rays @ normal)  # depth of the ray-plane hit at pixel centres
    assert (ids == 1).all(), f"{(ids == 1).mean():.3f} of the image covered"
    error_mm = np.abs(depth - expected) * 1000
    print(f"\nplane depth error: max {error_mm.max():.3f} mm")
    assert error_mm.max() < 1.0


def test_instance_pass_gives_pyrenders_own_segmentation_ids_and_depths_pixel_for_pixel():
    import pyrender

    from kgdata.render.pool import worker_renderer

    k = Intrinsics(577.5, 577.5, 319.5, 239.5, 640, 480)
    renderer = worker_renderer(640, 480)
    renderer.set_intrinsics(k)
    meshes = [trimesh.creation.icosphere(3, 0.08), trimesh.creation.box((0.1, 0.2, 0.05)),
              trimesh.creation.cylinder(0.04, 0.25), trimesh.creation.annulus(0.03, 0.06, 0.1)]
    renderer.set_objects(meshes)
    seg_map = {node: [index + 1] * 3 for index, node in enumerate(renderer._objects)}
    rng = np.random.default_rng(4)
    covered = []
    for _ in range(6):  # overlapping, tilted, some cut by the image border
        for index in range(len(meshes)):
            pose = trimesh.transformations.random_rotation_matrix(rng.random(3))
            pose[:3, 3] = [rng.uniform(-0.35, 0.35), rng.uniform(-0.25, 0.25),
                           rng.uniform(0.4, 0.9)]
            renderer.set_pose(index, pose)
        ids, depth = renderer.render_instances()
        # without the kgdata flags the pass goes through pyrender's own resolve and read-back
        theirs, their_depth = renderer._renderer.render(
            renderer._scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg_map)
        assert ids.dtype == np.uint8 and depth.dtype == np.float32
        np.testing.assert_array_equal(ids, theirs[..., 0])
        np.testing.assert_array_equal(depth, their_depth)
        covered.append(set(np.unique(ids)))
    assert all(len(c) >= 3 for c in covered)  # background and at least two objects each time
    for index in range(len(meshes)):
        renderer.set_pose(index, None)
    ids, depth = renderer.render_instances()
    assert not ids.any() and not depth.any()

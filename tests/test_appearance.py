"""Appearance: sources survive normalize and render with their colours, bad textures fall back,
shadows match geometry, anti-aliasing touches only silhouettes, textures map like pyrender's."""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from PIL import Image

from kgdata.batch.executors import LocalExecutor
from kgdata.config import LightConfig, NormalizeConfig, PlaneConfig, RenderConfig, SensorConfig
from kgdata.io.models import read_model
from kgdata.normalize.stage import run_normalize
from kgdata.render.background import Background, Plane, support_region
from kgdata.render.camera import Intrinsics
from kgdata.render.stage import run_render
from tests.test_render import frames_of, load_frame, similarity

REPO = Path(__file__).resolve().parents[1]
TABLE = REPO / "samples" / "backgrounds" / "table_000"
FLAT = LightConfig(ambient=(1.0, 1.0), sun=(0.0, 0.0), point=(0.0, 0.0), point_lights=0, tint=0.0,
                   match_background=False)
QUIET = SensorConfig(enabled=False)
RED, BLUE = np.array([220, 40, 30]), np.array([30, 60, 200])


def cylinder_with_uv(radius=0.04, height=0.12, sections=48) -> trimesh.Trimesh:
    """An open-ended-free cylinder (caps included) with per-vertex cylindrical UVs."""
    mesh = trimesh.creation.cylinder(radius, height, sections=sections)
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    corners = mesh.vertices[mesh.faces]
    # unweld so each corner has its own UV (no seam problems)
    vertices = corners.reshape(-1, 3)
    faces = np.arange(len(vertices)).reshape(-1, 3)
    u = np.arctan2(vertices[:, 1], vertices[:, 0]) / (2 * np.pi) + 0.5
    per_face = u.reshape(-1, 3)
    wrap = per_face.max(1, keepdims=True) - per_face.min(1, keepdims=True) > 0.5
    u = np.where(wrap & (per_face < 0.5), per_face + 1, per_face).ravel()
    v = vertices[:, 2] / height + 0.5
    return trimesh.Trimesh(vertices, faces, process=False), np.column_stack([u, v])


def checker(cells=16, px=128) -> np.ndarray:
    """(px, px, 3) uint8 red/blue checkerboard (its mean is the mean of the two colours)."""
    r, c = np.mgrid[0:px, 0:px] * cells // px
    return np.where(((r + c) % 2 == 0)[..., None], RED, BLUE).astype(np.uint8)


def write_obj_with_texture(folder: Path, mesh, uv, image, texture_name="texture.png",
                           write_texture=True):
    folder.mkdir(parents=True)
    lines = ["mtllib model.mtl"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv] + ["usemtl mat"]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in mesh.faces + 1]
    (folder / "model.obj").write_text("\n".join(lines) + "\n")
    (folder / "model.mtl").write_text(f"newmtl mat\nKd 1 1 1\nmap_Kd {texture_name}\n")
    if write_texture:
        Image.fromarray(image).save(folder / texture_name)


def write_dae_with_texture(folder: Path, mesh, uv, image) -> None:
    """A COLLADA file (pycollada, what trimesh reads DAE with) whose phong diffuse samples
    ``texture.png`` through per-corner UVs."""
    import collada
    from collada import geometry, material, scene, source

    folder.mkdir(parents=True)
    Image.fromarray(image).save(folder / "texture.png")
    dae = collada.Collada()
    picture = material.CImage("texture-image", "texture.png")
    surface = material.Surface("texture-surface", picture)
    sampler = material.Sampler2D("texture-sampler", surface)
    effect = material.Effect("effect", [surface, sampler], "phong",
                             diffuse=material.Map(sampler, "UVSET0"))
    mat = material.Material("material", "material", effect)
    dae.images.append(picture)
    dae.effects.append(effect)
    dae.materials.append(mat)
    shape = geometry.Geometry(dae, "geometry", "can", [
        source.FloatSource("verts", np.asarray(mesh.vertices, np.float32).ravel(), ("X", "Y", "Z")),
        source.FloatSource("uvs", np.asarray(uv, np.float32).ravel(), ("S", "T"))])
    inputs = source.InputList()
    inputs.addInput(0, "VERTEX", "#verts")
    inputs.addInput(1, "TEXCOORD", "#uvs", set="0")
    faces = np.asarray(mesh.faces, np.int32)
    shape.primitives.append(shape.createTriangleSet(np.stack([faces, faces], -1).ravel(),
                                                    inputs, "materialref"))
    dae.geometries.append(shape)
    bound = scene.MaterialNode("materialref", mat, inputs=[("UVSET0", "TEXCOORD", "0")])
    dae.scenes.append(scene.Scene("scene", [scene.Node("node", children=[
        scene.GeometryNode(shape, [bound])])]))
    dae.scene = dae.scenes[0]
    dae.write(str(folder / "model.dae"))


def mean_visible_color(out: Path) -> tuple[np.ndarray, int]:
    """Mean RGB over the eroded masks of every frame, and the pixel count."""
    values = []
    for prefix in frames_of(out):
        frame = load_frame(prefix)
        inside = cv2.erode((frame["mask"] != 255).astype(np.uint8), np.ones((5, 5), np.uint8))
        values.append(frame["color"][inside.astype(bool)].reshape(-1, 3))
    values = np.concatenate(values)
    return values.astype(float).mean(axis=0), len(values)


def flat_render(models: Path, out: Path, **options) -> dict:
    config = RenderConfig(models=[models], backgrounds=[TABLE], frames=2, frames_per_scene=2,
                          objects=1, min_visible_px=300, seed=3, lights=FLAT, shadows=False,
                          sensor=QUIET, categories=["can"], **options)
    return run_render(config, out, LocalExecutor(1))


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    """One can per appearance source, raw."""
    root = tmp_path_factory.mktemp("raw") / "meshes" / "can"
    mesh, uv = cylinder_with_uv()
    write_obj_with_texture(root / "obj_texture", mesh, uv, checker())
    textured = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False,
                               visual=trimesh.visual.TextureVisuals(
                                   uv=uv, material=trimesh.visual.material.PBRMaterial(
                                       baseColorTexture=Image.fromarray(checker()),
                                       baseColorFactor=[255, 255, 255, 255])))
    write_dae_with_texture(root / "dae_texture", mesh, uv, checker())
    (root / "glb_texture").mkdir()
    (root / "glb_texture" / "model.glb").write_bytes(
        trimesh.exchange.gltf.export_glb(trimesh.Scene(textured)))
    solid = trimesh.creation.cylinder(0.04, 0.12, sections=48)
    solid = solid.subdivide().subdivide()
    rng = np.random.default_rng(0)
    picks = rng.random(len(solid.vertices)) < 0.5
    colors = np.where(picks[:, None], RED, BLUE)
    solid.visual = trimesh.visual.ColorVisuals(solid, vertex_colors=np.column_stack(
        [colors, np.full(len(colors), 255)]).astype(np.uint8))
    (root / "ply_colors").mkdir()
    (root / "ply_colors" / "model.ply").write_bytes(trimesh.exchange.ply.export_ply(solid))
    (root / "stl_plain").mkdir()
    (root / "stl_plain" / "model.stl").write_bytes(trimesh.exchange.stl.export_stl(solid))
    return root.parent


@pytest.fixture(scope="module")
def normalised(sources, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("models")
    report = run_normalize(NormalizeConfig(), sources, out, LocalExecutor(1), figure=False)
    assert not report["failed"], report["failed"]
    return out, report


def test_each_source_keeps_its_appearance(normalised):
    out, _ = normalised
    kinds = {name: read_model(out / "can" / name).meta["appearance"]["kind"]
             for name in ("obj_texture", "glb_texture", "dae_texture", "ply_colors",
                          "stl_plain")}
    assert kinds == {"obj_texture": "texture", "glb_texture": "texture",
                     "dae_texture": "texture", "ply_colors": "vertex_colors",
                     "stl_plain": "none"}
    folder = out / "can" / "obj_texture"
    assert (folder / "model.mtl").is_file() and (folder / "texture_0.png").is_file()
    assert "map_Kd texture_0.png" in (folder / "model.mtl").read_text()
    assert not (out / "can" / "stl_plain" / "model.mtl").exists()
    # the geometry a geometry-only reader sees is the NOCS mesh (bbox centred, diagonal 1)
    for name in kinds:
        vertices = read_model(out / "can" / name).mesh().vertices
        lo, hi = vertices.min(0), vertices.max(0)
        assert np.allclose((lo + hi) / 2, 0, atol=1e-6)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("name", ["obj_texture", "glb_texture", "dae_texture", "ply_colors"])
def test_rendered_colour_is_the_source_albedo(normalised, tmp_path, name):
    out, _ = normalised
    models = tmp_path / "models"
    (models / "can").mkdir(parents=True)
    os.symlink(out / "can" / name, models / "can" / name)
    report = flat_render(models, tmp_path / "out")
    assert report["frames_written"] == 2
    mean, count = mean_visible_color(tmp_path / "out")
    # checkerboard and random two-colour vertex colours: the area-weighted mean albedo is the
    # mean of the two colours (half the area each), visible from any side
    expected = (RED + BLUE) / 2.0
    print(f"\n{name}: mean {mean.round(1)} over {count} px, expected {expected}")
    assert count > 500
    assert np.abs(mean - expected).max() <= 10.0


def test_untextured_model_gets_a_procedural_texture(normalised, tmp_path):
    out, _ = normalised
    models = tmp_path / "models"
    (models / "can").mkdir(parents=True)
    os.symlink(out / "can" / "stl_plain", models / "can" / "stl_plain")
    flat_render(models, tmp_path / "flat", textures="flat")
    flat_render(models, tmp_path / "procedural")
    spreads = {}
    for kind in ("flat", "procedural"):
        frame = load_frame(frames_of(tmp_path / kind)[0])
        inside = cv2.erode((frame["mask"] != 255).astype(np.uint8), np.ones((5, 5), np.uint8))
        spreads[kind] = frame["color"][inside.astype(bool)].astype(float).std(axis=0).max()
    print(f"\ncolour spread inside the mask: {spreads}")
    assert spreads["flat"] < 1.0  # one albedo under flat light: uniform
    assert spreads["procedural"] > 10.0  # a label, stripes and marks


def test_bad_textures_warn_name_the_file_and_fall_back(tmp_path):
    mesh, uv = cylinder_with_uv()
    root = tmp_path / "raw" / "can"
    write_obj_with_texture(root / "missing", mesh, uv, checker(), write_texture=False)
    write_obj_with_texture(root / "corrupt", mesh, uv, checker())
    (root / "corrupt" / "texture.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 50)
    write_obj_with_texture(root / "unsupported", mesh, uv, checker(), texture_name="tex.xyz",
                           write_texture=False)
    (root / "unsupported" / "tex.xyz").write_bytes(b"not an image format")
    write_obj_with_texture(root / "huge", mesh, uv, np.zeros((2, 2, 3), np.uint8),
                           write_texture=False)
    Image.fromarray(np.full((8, 8200, 3), 200, np.uint8)).save(root / "huge" / "texture.png")
    write_obj_with_texture(root / "uv_range", mesh, uv * 3.0 - 1.0, checker())
    out = tmp_path / "models"
    report = run_normalize(NormalizeConfig(), tmp_path / "raw", out, LocalExecutor(1), figure=False)
    assert not report["failed"], report["failed"]
    warnings = {key.split("/")[1]: " | ".join(w) for key, w in report["warnings"].items()}
    assert "texture.png is missing; the material colour is used instead" in warnings["missing"]
    assert "texture.png cannot be decoded" in warnings["corrupt"]
    assert "material colour is used instead" in warnings["corrupt"]
    assert "tex.xyz has an unsupported format" in warnings["unsupported"]
    assert "texture.png is 8200x8" in warnings["huge"] and "downscaled to 4096" in warnings["huge"]
    assert "UVs outside [0, 1]" in warnings["uv_range"] and "repeat" in warnings["uv_range"]
    for name in ("missing", "corrupt", "unsupported"):
        meta = read_model(out / "can" / name).meta
        assert meta["appearance"]["kind"] == "material", name
        assert meta["appearance"]["materials"][0]["texture"] is None
    huge = read_model(out / "can" / "huge").meta["appearance"]["materials"][0]["texture"]
    assert huge["size"] == [4096, 4]
    assert read_model(out / "can" / "uv_range").meta["appearance"]["kind"] == "texture"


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
    look = background_look(background, support)  # the lights are given: only its points count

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


# --- anti-aliasing and labels ------------------------------------------------------------------

def test_antialiasing_touches_only_silhouettes_and_labels_stay_exact(tmp_path):
    from tests.conftest import link_sample_meshes

    raw = link_sample_meshes(tmp_path / "raw" / "meshes",
                             ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000",
                              "can/can_001", "laptop/laptop_000", "mug/mug_001"))
    outs = {}
    for aa in (True, False):
        config = RenderConfig(models=[raw], backgrounds=[TABLE], frames=2, frames_per_scene=2,
                              objects=4, min_visible_px=300, seed=11, antialias=aa,
                              sensor=QUIET)
        outs[aa] = tmp_path / f"aa_{aa}"
        run_render(config, outs[aa], LocalExecutor(1))
    camera = json.loads((outs[True] / "00000" / "scene_camera.json").read_text())
    k = np.array(camera["K"])
    errors, changed_total = [], 0
    for prefix in frames_of(outs[True]):
        other = outs[False] / prefix.relative_to(outs[True])
        for suffix in ("mask.png", "coord.png", "depth.png", "composed.png"):
            assert Path(f"{prefix}_{suffix}").read_bytes() == Path(f"{other}_{suffix}").read_bytes()
        on, off = load_frame(prefix), load_frame(other)
        mask = on["mask"]
        grown = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        shrunk = cv2.erode(mask, np.ones((3, 3), np.uint8))
        silhouette = grown != shrunk  # a label changes within the pixel's 3x3 neighbourhood
        changed = (on["color"] != off["color"]).any(axis=2)
        changed_total += changed.sum()
        assert not (changed & ~silhouette).any()
        # pose recovery from NOCS map + depth, as the field's preprocessing does it
        h, w = mask.shape
        vv, uu = np.mgrid[0:h, 0:w]
        for inst in on["label"]["instances"]:
            where = (mask == inst["inst_id"]) & (on["depth"] > 0)
            if where.sum() < 500:
                continue
            z = on["depth"][where] / 1000.0
            points = np.column_stack([(uu[where] - k[0, 2]) * z / k[0, 0],
                                      (vv[where] - k[1, 2]) * z / k[1, 1], z])
            s, r, t = similarity(on["coord"][where].astype(float), points)
            srt, r_true = np.array(inst["sRT"]), np.array(inst["R"])
            if inst["category"] in ("bottle", "bowl", "can"):
                angle = np.arccos(np.clip(r_true[:, 1] @ r[:, 1], -1, 1))
            else:
                angle = np.arccos(np.clip((np.trace(r_true.T @ r) - 1) / 2, -1, 1))
            errors.append((np.degrees(angle), np.linalg.norm(t - srt[:3, 3]) * 100))
    errors = np.array(errors)
    print(f"\n{changed_total} px changed by anti-aliasing; {len(errors)} instances: worst "
          f"{errors[:, 0].max():.3f} deg, {errors[:, 1].max():.3f} cm")
    assert changed_total > 100
    assert len(errors) >= 4
    assert errors[:, 0].max() <= 0.3 and errors[:, 1].max() <= 0.1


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
    error = ours[inside] * 255.0 - theirs[inside].astype(float)
    psnr = 10 * np.log10(255.0**2 / np.mean(error**2))
    print(f"\n{instance}: PSNR {psnr:.1f} dB over {inside.sum()} px")
    assert inside.sum() > 5000
    assert psnr >= 30.0


# --- the background camera's look ---------------------------------------------------------------

def test_sensor_look_stays_on_the_objects_and_matches_the_measured_noise():
    from kgdata.render.sensor import apply_sensor, noise_level

    rng = np.random.default_rng(0)
    image = np.full((240, 320, 3), 120, np.uint8)
    region = np.zeros((240, 320), bool)
    region[60:180, 80:240] = True
    config = SensorConfig(blur_px=(0.0, 0.0), gain=(1.0, 1.0), jpeg_quality=(70, 90))
    out = apply_sensor(image, region, config, 2.5, rng)
    far = ~cv2.dilate(region.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    assert np.array_equal(out[far], image[far])  # the background keeps its pixels
    plain = apply_sensor(image, region, SensorConfig(blur_px=(0.0, 0.0), gain=(1.0, 1.0)),
                         2.5, np.random.default_rng(1))
    measured = noise_level(plain, region)
    print(f"\nnoise level read back: {measured:.2f} (asked 2.5)")
    assert abs(measured - 2.5) < 0.4
    assert out[region].std() > 1.0


def test_noise_level_reads_the_sensor_not_the_table_texture():
    """Wood-like grain (stripes and knots, up to ±18 levels) plus sensor noise of sigma 1:
    the block estimate reads the noise (the old whole-table spread read 1.24), grain alone
    next to nothing."""
    from kgdata.render.sensor import _unit_noise_level, noise_level, sensor_noise

    rng = np.random.default_rng(3)
    rows, cols = np.mgrid[0:240, 0:320]
    grain = (12 * np.sin(cols / 4.0 + 2 * np.sin(rows / 23.0))
             + 6 * np.sin(rows / 2.5 + cols / 41.0))
    grain[rows % 40 < 20] = 0.0  # flat planks between grained ones
    table = np.ones((240, 320), bool)
    noise = sensor_noise(rng, table) / _unit_noise_level()
    image = np.clip(np.round(110 + grain[..., None] + noise), 0, 255).astype(np.uint8)
    bare = np.clip(np.round(110 + grain[..., None] + np.zeros(3)), 0, 255).astype(np.uint8)
    measured = noise_level(image, table)
    print(f"\nnoise on grain + sigma 1: {measured:.2f}; grain alone {noise_level(bare, table):.2f}")
    assert abs(measured - 1.0) < 0.12
    assert noise_level(bare, table) < 0.1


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
    luminance, balance = table_statistics(np.round(image).astype(np.uint8), table)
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
        irradiance,
        random_lighting,
        table_irradiance,
    )

    normal = np.array([0.0, -0.6, -0.8])
    plane = Plane(tuple(normal), 0.7)
    config = LightConfig(table_albedo=(0.4, 0.4))
    lighting = random_lighting(np.random.default_rng(4), plane, config, (0.07, np.ones(3)))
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
        assert 0 < (got == 0).sum() and 0 < ((got > 0) & (got < 1)).sum()


def test_gradient_at_chosen_pixels_is_numpys_gradient():
    from kgdata.render.sensor import gradient_magnitude

    image = np.random.default_rng(2).uniform(0, 255, (37, 53)).astype(np.float32)
    rows, cols = np.nonzero(np.random.default_rng(3).random(image.shape) < 0.3)
    rows, cols = np.append(rows, [0, 36, 5]), np.append(cols, [7, 52, 0])  # borders too
    expected = np.hypot(*np.gradient(image))[rows, cols]
    assert np.array_equal(gradient_magnitude(image, rows, cols), expected)


def test_a_sharpened_background_gives_sharpened_inserts():
    """A camera that unsharp-masks its frames reads sharper than a step edge; the inserted
    layer is sharpened until the same estimator reads the same on it."""
    from kgdata.render.sensor import apply_sensor, blur_level, unsharp

    rng = np.random.default_rng(6)
    table = np.ones((240, 320), bool)
    region = np.zeros((240, 320), bool)
    region[70:170, 100:220] = True
    insert = _rectangles(np.random.default_rng(5)).astype(np.uint8)
    plain = blur_level(insert, region)
    for amount in (0.4, 1.0):
        scene = unsharp(_rectangles(rng).astype(np.float32), amount)
        background = np.clip(np.round(scene), 0, 255).astype(np.uint8)
        reading = blur_level(background, table)
        frame = background.copy()
        frame[region] = insert[region]
        config = SensorConfig(gain=(1.0, 1.0), noise="none")
        out = apply_sensor(frame, region, config, 0.0, np.random.default_rng(0), reading)
        inserted = blur_level(out, region)
        print(f"\nbackground sharpened by {amount}: reads {reading:.2f}; insert {plain:.2f} -> "
              f"{inserted:.2f}")
        assert reading < plain - 0.05
        assert abs(inserted - reading) < 0.06


def test_multi_material_parts_keep_their_materials(tmp_path):
    """samples' split bottle: a textured body (body.mtl) and a cap with a plain colour (cap.mtl)."""
    raw = tmp_path / "raw" / "bottle"
    raw.mkdir(parents=True)
    os.symlink(REPO / "samples" / "meshes" / "bottle" / "bottle_000", raw / "bottle_000")
    report = run_normalize(NormalizeConfig(), tmp_path / "raw", tmp_path / "models",
                           LocalExecutor(1), figure=False)
    assert not report["failed"], report["failed"]
    record = read_model(tmp_path / "models" / "bottle" / "bottle_000")
    materials = record.meta["appearance"]["materials"]
    assert len(materials) == 2
    textured = [m for m in materials if m["texture"] is not None]
    plain = [m for m in materials if m["texture"] is None]
    assert len(textured) == 1 and len(plain) == 1
    kd = next(line for line in (raw / "bottle_000" / "cap.mtl").read_text().splitlines()
              if line.startswith("Kd"))
    kd_rgb = [float(v) for v in kd.split()[1:]]
    assert np.allclose(plain[0]["color"][:3], kd_rgb, atol=0.5 / 255 + 1e-4)  # trimesh: 8 bit
    # the cap's faces are the plain ones: the cap is the top of the bottle (NOCS +y)
    appearance, mesh = record.appearance(), record.mesh()
    cap_index = next(i for i, m in enumerate(appearance.materials) if m.texture is None)
    centres = mesh.triangles_center
    cap = appearance.face_material == cap_index
    assert cap.sum() > 0 and centres[cap, 1].min() > centres[~cap, 1].mean()


def _rectangles(rng: np.random.Generator, shape=(240, 320), count=30) -> np.ndarray:
    """(H, W, 3) uint8 grey random rectangles: sharp edges of many contrasts."""
    image = np.full(shape, 128.0, np.float32)
    for _ in range(count):
        y, x = rng.integers(0, shape[0] - 20), rng.integers(0, shape[1] - 20)
        h, w = rng.integers(15, 80, 2)
        image[y:y + h, x:x + w] = rng.uniform(30, 220)
    return np.dstack([image] * 3)


def test_blur_is_measured_on_the_background_and_matched_on_the_inserts():
    from kgdata.render.sensor import apply_sensor, blur_level

    rng = np.random.default_rng(4)
    table = np.ones((240, 320), bool)
    region = np.zeros((240, 320), bool)
    region[70:170, 100:220] = True
    insert = _rectangles(np.random.default_rng(5))  # the rendered layer: sharp edges
    readings, inserts = [], []
    for sigma in (0.0, 1.0, 2.0):
        scene = _rectangles(rng)
        if sigma:
            scene = cv2.GaussianBlur(scene, (0, 0), sigma)
        background = np.clip(np.round(scene + rng.normal(0, 1.5, scene.shape)), 0, 255
                             ).astype(np.uint8)
        readings.append(blur_level(background, table))
        frame = background.copy()
        frame[region] = insert.astype(np.uint8)[region]
        config = SensorConfig(gain=(1.0, 1.0), noise="none")
        out = apply_sensor(frame, region, config, 0.0, np.random.default_rng(0), readings[-1])
        inserts.append(blur_level(out, region))
    print(f"\nbackground blur read {readings}, inserts after matching {inserts}")
    assert readings[0] < readings[1] - 0.2 < readings[2] - 0.6  # the estimator sees the blur
    for background, inserted in zip(readings, inserts, strict=True):
        assert abs(inserted - background) < 0.25
    assert inserts[2] > inserts[0] + 0.8  # a blurred background gives blurred inserts

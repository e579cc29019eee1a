"""Appearance: every source (OBJ and DAE textures, GLB, PLY vertex colours, plain STL, parts with
their own materials) survives normalize; bad textures warn, name the file and fall back."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh
from PIL import Image

from kgdata.batch.executors import LocalExecutor
from kgdata.color import ALBEDO_BOUNDS, LUMA, to_linear
from kgdata.config import NormalizeConfig
from kgdata.io.models import read_model
from kgdata.mesh.appearance import (
    Appearance,
    Material,
    clamp_albedo,
    load_appearance,
)
from kgdata.normalize.stage import run_normalize
from tests.appearance_fixtures import checker, cylinder_with_uv, write_obj_with_texture
from tests.conftest import REPO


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
    assert "texture.png is missing; the appearance is unknown" in warnings["missing"]
    assert "texture.png cannot be decoded" in warnings["corrupt"]
    assert "appearance is unknown" in warnings["corrupt"]
    assert "tex.xyz has an unsupported format" in warnings["unsupported"]
    assert "texture.png is 8200x8" in warnings["huge"] and "downscaled to 4096" in warnings["huge"]
    assert "UVs outside [0, 1]" in warnings["uv_range"] and "repeat" in warnings["uv_range"]
    for name in ("missing", "corrupt", "unsupported"):
        meta = read_model(out / "can" / name).meta
        assert meta["appearance"]["kind"] == "unknown", name
        assert meta["appearance"]["drawn"] == "procedural", name
        assert meta["appearance"]["materials"][0]["texture"] is None
        assert any(r.startswith("model.mtl: material mat: texture ")
                   for r in meta["appearance"]["unknown"]), meta["appearance"]
        assert "model.obj: the appearance carries no information" in warnings[name]
    huge = read_model(out / "can" / "huge").meta["appearance"]["materials"][0]["texture"]
    assert huge["size"] == [4096, 4]
    assert read_model(out / "can" / "uv_range").meta["appearance"]["kind"] == "texture"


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


def write_plain_obj(folder, mesh, mtl: str | None) -> None:
    """An OBJ of ``mesh`` using material ``mat`` of ``model.mtl`` (written when ``mtl``)."""
    folder.mkdir(parents=True)
    lines = ["mtllib model.mtl", "usemtl mat"] + [f"v {x:.6f} {y:.6f} {z:.6f}"
                                                  for x, y, z in mesh.vertices]
    lines += [f"f {a} {b} {c}" for a, b, c in mesh.faces + 1]
    (folder / "model.obj").write_text("\n".join(lines) + "\n")
    if mtl is not None:
        (folder / "model.mtl").write_text(f"newmtl mat\n{mtl}\n")


def write_colored_ply(folder, colors: np.ndarray) -> None:
    mesh = trimesh.creation.cylinder(0.04, 0.12, sections=24)
    rgba = np.column_stack([np.broadcast_to(colors, (len(mesh.vertices), 3)),
                            np.full(len(mesh.vertices), 255)]).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rgba)
    folder.mkdir(parents=True)
    (folder / "model.ply").write_bytes(trimesh.exchange.ply.export_ply(mesh))


@pytest.fixture(scope="module")
def colour_cases(tmp_path_factory):
    """Cans whose only appearance is a colour: defaults, bad values, real colours; normalised."""
    raw = tmp_path_factory.mktemp("colours") / "raw" / "can"
    mesh = trimesh.creation.cylinder(0.04, 0.12, sections=24)
    for name, mtl in {"kd_white": "Kd 1 1 1", "kd_blender_grey": "Kd 0.64 0.64 0.64",
                      "kd_blender_28": "Kd 0.800000 0.800000 0.800000", "no_kd": "Ns 10",
                      "kd_nan": "Kd nan nan nan", "kd_over": "Kd 1.5 0.2 0.2",
                      "kd_negative": "Kd -0.2 0.5 0.5", "kd_red": "Kd 0.7 0.1 0.1",
                      "kd_black": "Kd 0 0 0"}.items():
        write_plain_obj(raw / name, mesh, mtl)
    write_colored_ply(raw / "ply_constant", np.array([200, 200, 200]))
    rng = np.random.default_rng(1)
    varied = trimesh.creation.cylinder(0.04, 0.12, sections=24)
    write_colored_ply(raw / "ply_varied", rng.integers(40, 220, (len(varied.vertices), 3)))
    out = raw.parent.parent / "models"
    report = run_normalize(NormalizeConfig(), raw.parent, out, LocalExecutor(1), figure=False)
    assert not report["failed"], report["failed"]
    warnings = {key.split("/")[1]: " | ".join(w) for key, w in report["warnings"].items()}
    return out / "can", warnings


UNKNOWN = {"kd_white": "model.mtl: material mat has the default colour 1 1 1",
           "kd_blender_grey": "model.mtl: material mat has the default colour 0.64 0.64 0.64",
           "kd_blender_28": "model.mtl: material mat has the default colour 0.8 0.8 0.8",
           "no_kd": "model.mtl: material mat has neither a colour (Kd) nor a texture",
           "kd_nan": "model.mtl: material mat has Kd nan nan nan, not an albedo in [0, 1]",
           "kd_over": "model.mtl: material mat has Kd 1.5 0.2 0.2, not an albedo in [0, 1]",
           "kd_negative": "model.mtl: material mat has Kd -0.2 0.5 0.5",
           "ply_constant": "every vertex colour is 200 200 200"}


@pytest.mark.parametrize("name", sorted(UNKNOWN))
def test_a_colour_that_carries_no_information_is_unknown_warned_and_recorded(colour_cases,
                                                                            name):
    models, warnings = colour_cases
    record = read_model(models / name).meta["appearance"]
    assert record["kind"] == "unknown" and record["drawn"] == "procedural", record
    assert any(UNKNOWN[name] in reason for reason in record["unknown"]), record["unknown"]
    source = "model.ply" if name.startswith("ply") else "model.obj"
    assert f"{source}: the appearance carries no information" in warnings[name]
    assert UNKNOWN[name] in warnings[name]
    assert "albedo_clamp" not in record  # unknown appearance is kept as the file gives it


def linear_luminance(display) -> np.ndarray:
    return to_linear(np.asarray(display, float)) @ LUMA


def test_real_colours_are_known_and_clamped_into_the_albedo_range(colour_cases):
    models, warnings = colour_cases
    red = read_model(models / "kd_red").meta["appearance"]
    assert red["kind"] == "material" and red["drawn"] == "source"
    assert red["albedo_clamp"]["materials"] == 0 and "kd_red" not in warnings
    black = read_model(models / "kd_black").meta["appearance"]
    assert black["kind"] == "material" and black["albedo_clamp"]["materials"] == 1
    assert black["albedo_clamp"]["of"] == "linear luminance"
    assert linear_luminance(black["materials"][0]["color"][:3]) == pytest.approx(
        ALBEDO_BOUNDS[0], rel=0.01)
    assert "albedo outside the range of real materials moved into it (1 materials)" \
        in warnings["kd_black"]
    varied = read_model(models / "ply_varied")
    assert varied.meta["appearance"]["kind"] == "vertex_colors"
    assert varied.meta["appearance"]["albedo_clamp"]["vertex_colors"] == 0


def test_clamp_moves_only_albedo_outside_the_bounds_and_counts_it():
    texture = np.array([[[255, 255, 255], [0, 0, 0], [128, 90, 60], [5, 5, 5]]], np.uint8)
    material = Material("m", np.ones(4), texture, source_texture="t.png")
    colors = np.array([[[252, 252, 252, 255], [120, 80, 200, 255], [2, 2, 2, 255]]], np.uint8)
    # one face whose UVs cover the left half of the texture: texels 0 and 1 of the row
    uv = np.array([[[0.0, 0.0], [0.5, 0.0], [0.0, 1.0]]], np.float32)
    appearance = Appearance([material], np.zeros(1, np.int32), uv, colors)
    clamped = clamp_albedo(appearance)
    assert clamped.clamped == {"materials": 0, "texels": 2, "atlas_texels": 1,
                               "vertex_colors": 2}
    luminance = linear_luminance(clamped.materials[0].texture.reshape(-1, 3) / 255.0)
    assert (luminance >= ALBEDO_BOUNDS[0] * 0.97).all()
    assert (luminance <= ALBEDO_BOUNDS[1] * 1.01).all()
    assert (clamped.materials[0].texture[0, 2] == texture[0, 2]).all()  # inside: untouched
    assert (clamped.colors[0, 1] == colors[0, 1]).all()
    assert linear_luminance(clamped.colors[0, 0, :3] / 255) == pytest.approx(ALBEDO_BOUNDS[1],
                                                                            rel=0.01)
    assert (appearance.materials[0].texture == texture).all()  # the input is not modified
    # a saturated dark red is within the bounds in linear light (its luma alone is not)
    red = np.array([[[128, 13, 13]]], np.uint8)
    kept = clamp_albedo(Appearance([Material("r", np.ones(4), red, source_texture="t")],
                                   np.zeros(1, np.int32), uv))
    assert kept.clamped["texels"] == 0 and (kept.materials[0].texture == red).all()
    # a bright colour keeps its chromaticity: linear channel ratios
    warm = clamp_albedo(Appearance([Material("w", np.ones(4), np.array(
        [[[255, 250, 120]]], np.uint8), source_texture="t")], np.zeros(1, np.int32), uv))
    before = to_linear(np.array([255, 250, 120]) / 255.0)
    after = to_linear(warm.materials[0].texture[0, 0] / 255.0)
    assert warm.clamped["texels"] == 1
    assert after[2] / after[0] == pytest.approx(before[2] / before[0], rel=0.05)


def test_a_textured_materials_colour_is_folded_in_where_the_clamp_moves_texels():
    texture = np.full((2, 2, 3), 250, np.uint8)
    material = Material("m", np.array([0.1, 0.1, 0.1, 1.0]), texture, source_texture="t.png")
    uv = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [1.0, 1.0], [0.0, 1.0]]],
                  np.float32)
    clamped = clamp_albedo(Appearance([material], np.zeros(2, np.int32), uv))
    drawn = clamped.materials[0].texture[..., :3] / 255.0 * clamped.materials[0].color[:3]
    assert linear_luminance(drawn) == pytest.approx(np.full((2, 2), ALBEDO_BOUNDS[0]), rel=0.05)
    assert clamped.clamped["texels"] == 4 and clamped.clamped["atlas_texels"] == 0


SAMPLE_FILES = sorted(p for p in (REPO / "samples" / "meshes").rglob("*")
                      if p.suffix in (".obj", ".glb", ".ply"))


@pytest.mark.parametrize("path", SAMPLE_FILES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_the_samples_baked_materials_are_known_and_already_within_the_range(path):
    appearance = load_appearance(path).appearance
    assert appearance.kind in ("texture", "vertex_colors", "material"), \
        appearance.unknown_reasons()
    assert clamp_albedo(appearance).clamped == {"materials": 0, "texels": 0,
                                                "atlas_texels": 0, "vertex_colors": 0}


def test_scans_without_their_texture_are_unknown_and_complete_scans_known(test_data):
    meshes = test_data / "meshes"
    soup = meshes / "can" / "ycb_YcbTomatoSoupCan" / "textured_simple_reoriented.obj"
    bowl = meshes / "bowl" / "gso_Room_Essentials_Bowl_Turquiose" / "model_0.obj"
    if not (soup.is_file() and bowl.is_file()):
        pytest.skip("the YCB soup can or the GSO bowl is not in the test data")
    unknown = load_appearance(soup).appearance
    assert unknown.kind == "unknown"
    assert unknown.unknown_reasons() == ["textured_simple_reoriented.mtl: material "
                                         "material_0: texture texture_map.png is missing"]
    assert load_appearance(bowl).appearance.kind == "texture"


def test_a_texture_without_kd_is_drawn_as_it_is_not_darkened_by_a_default(tmp_path):
    mesh, uv = cylinder_with_uv()
    write_obj_with_texture(tmp_path / "no_kd", mesh, uv, checker())
    (tmp_path / "no_kd" / "model.mtl").write_text("newmtl mat\nmap_Kd texture.png\n")
    appearance = load_appearance(tmp_path / "no_kd" / "model.obj").appearance
    assert appearance.kind == "texture"
    assert appearance.materials[0].color.tolist() == [1.0, 1.0, 1.0, 1.0]


def test_a_missing_texture_is_unknown_also_where_trimesh_renames_the_material(tmp_path):
    """A material name with two spaces: trimesh calls it ``material_0``, so the MTL's record is
    not found by name; the texture it names is still missing, so the material is unknown (not a
    silent 0.4 grey)."""
    mesh, uv = cylinder_with_uv()
    write_obj_with_texture(tmp_path / "renamed", mesh, uv, checker(), write_texture=False)
    obj = tmp_path / "renamed" / "model.obj"
    obj.write_text(obj.read_text().replace("usemtl mat", "usemtl my  mat"))
    (tmp_path / "renamed" / "model.mtl").write_text(
        "newmtl my  mat\nKd 0.5 0.5 0.5\nmap_Kd texture.png\n")
    appearance = load_appearance(obj).appearance
    assert appearance.materials[0].name not in ("my  mat", "my mat")  # trimesh's own name
    assert appearance.kind == "unknown"
    assert appearance.materials[0].unknown == "model.obj: texture texture.png is missing"

"""Appearance: every source (OBJ and DAE textures, GLB, PLY vertex colours, plain STL, parts with
their own materials) survives normalize; bad textures warn, name the file and fall back."""

from __future__ import annotations

import os

import numpy as np
import pytest
from PIL import Image

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.io.models import read_model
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

"""Raw cans of every appearance source (OBJ and DAE textures, GLB, PLY vertex colours, plain
STL) and their normalised models, built once per session (a plugin of tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.normalize.stage import run_normalize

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


@pytest.fixture(scope="session")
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


@pytest.fixture(scope="session")
def normalised(sources, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("models")
    report = run_normalize(NormalizeConfig(), sources, out, LocalExecutor(1), figure=False)
    assert not report["failed"], report["failed"]
    return out, report

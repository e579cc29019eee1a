"""The committed ``samples/`` folder: small, deliberately messy raw inputs for the demo.

Layout written under ``out_dir``::

    meshes/<category>/<instance>/<file>   one mesh per folder (obj / ply / stl / glb)
    meshes/<category>/<instance>.<ext>    one instance per run given as a bare file
    meshes/bottle/<instance>/{body,cap}.obj  one instance split into parts to be merged
    backgrounds/table_000/{color.png, depth.png, intrinsics.json, plane.json}
    manifest.json                          the truth about every file (see below)

The meshes are procedural instances (:mod:`kgdata.shapes.procedural`) with procedural materials
(:mod:`kgdata.render.textures`), stored the way real data arrives: OBJ with an MTL and a PNG
texture (the split bottle's cap with a plain MTL colour: two materials), GLB with the texture
embedded, PLY with the texture baked into vertex colours, STL without appearance; in metres,
centimetres or millimetres, z-up or y-up, with an arbitrary yaw about the up axis and the
origin on the object's base. ``manifest.json`` records per instance the
transform from the canonical metric frame to the file's coordinates and the true canonical
extents, so tests can check what ``kgdata normalize`` recovers. Same seed => same bytes.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh
from PIL import Image

from kgdata.color import bounded_albedo
from kgdata.geometry import rotation_about_y
from kgdata.io.atomic import write_bytes, write_json
from kgdata.render.textures import procedural_appearance
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import CATEGORIES, generate_parts
from kgdata.synth.background import make_table_background

#: Side (px) of the sample textures (small: samples/ stays a few MB).
SAMPLE_TEXTURE_PX = 128

FORMATS: tuple[str, ...] = ("obj", "ply", "stl", "glb")
#: Length of one file unit in metres.
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: OBJ decimals per unit: micrometre resolution whatever the unit.
_OBJ_DIGITS = {"m": 6, "cm": 4, "mm": 3}
#: Canonical y-up -> z-up (rotation of +90 degrees about x: y -> z, z -> -y).
_Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

SPLIT_CATEGORY = "bottle"  # its first instance is written as body + cap part files
BARE_FILE_CATEGORY = "can"  # its first instance is a file directly under meshes/can/


def raw_transform(points_m: np.ndarray, yaw: float, up: str, unit: str,
                  shift: np.ndarray) -> np.ndarray:
    """(4, 4) canonical metric frame -> file coordinates, as an authoring tool would leave it.

    Yaw ``yaw`` (rad) about canonical y, then y-up -> z-up when ``up == "z"``, then the origin
    moved to the middle of the object's base plus a horizontal ``shift`` (2,) m, then metres ->
    ``unit``. ``points_m`` (N, 3) are the canonical vertices, needed to find the base.
    """
    rotation = rotation_about_y(yaw)
    if up == "z":
        rotation = _Y_TO_Z @ rotation
    rotated = points_m @ rotation.T
    up_axis = 2 if up == "z" else 1
    across = [a for a in range(3) if a != up_axis]
    offset = np.zeros(3)
    offset[up_axis] = -rotated[:, up_axis].min()
    offset[across] = shift
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, offset
    return np.diag([1 / UNITS[unit]] * 3 + [1.0]) @ transform


def _png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("cv2 could not encode a PNG")
    return data.tobytes()


def textured_obj(mesh: trimesh.Trimesh, uv: np.ndarray | None, unit: str, mtl_name: str,
                 material: str) -> str:
    """OBJ text with ``vt`` lines and per-corner UV indices ((F, 3, 2) ``uv``), or faces
    without UVs (``uv`` None), using ``material`` from ``mtl_name``."""
    digits = _OBJ_DIGITS[unit]
    lines = ["# kgdata synthetic sample", f"mtllib {mtl_name}"]
    lines += [f"v {x:.{digits}f} {y:.{digits}f} {z:.{digits}f}" for x, y, z in mesh.vertices]
    faces = np.asarray(mesh.faces) + 1
    if uv is not None:
        table, corner = np.unique(np.round(uv.reshape(-1, 2), 4), axis=0, return_inverse=True)
        lines += [f"vt {a:.4f} {b:.4f}" for a, b in table]
        corner = corner.reshape(-1, 3) + 1
    lines.append(f"usemtl {material}")
    for index, (a, b, c) in enumerate(faces):
        if uv is None:
            lines.append(f"f {a} {b} {c}")
        else:
            ta, tb, tc = corner[index]
            lines.append(f"f {a}/{ta} {b}/{tb} {c}/{tc}")
    return "\n".join(lines) + "\n"


def _corner_mesh(mesh: trimesh.Trimesh, uv: np.ndarray, image: np.ndarray, roughness: float,
                 metallic: float) -> trimesh.Trimesh:
    """The mesh with one vertex per (position, UV) pair and a textured PBR material (GLB)."""
    faces = np.asarray(mesh.faces)
    keys = np.column_stack([faces.reshape(-1, 1), np.round(uv.reshape(-1, 2), 4) * 1e4])
    unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    vertices = np.asarray(mesh.vertices)[faces.reshape(-1)[first]]
    material = trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(image), baseColorFactor=[255, 255, 255, 255],
        roughnessFactor=roughness, metallicFactor=metallic)
    return trimesh.Trimesh(vertices, inverse.reshape(-1, 3), process=False,
                           visual=trimesh.visual.TextureVisuals(
                               uv=uv.reshape(-1, 2)[first], material=material))


def _baked_colors(mesh: trimesh.Trimesh, uv: np.ndarray, image: np.ndarray) -> np.ndarray:
    """(V, 4) uint8 vertex colours: the texture at each vertex's (first corner's) UV."""
    h, w = image.shape[:2]
    first = np.zeros((len(mesh.vertices), 2))
    first[np.asarray(mesh.faces)[:, ::-1].ravel()] = uv[:, ::-1].reshape(-1, 2)
    col = (np.mod(first[:, 0], 1.0) * w).astype(int).clip(0, w - 1)
    row = ((1.0 - np.mod(first[:, 1], 1.0)) * h).astype(int).clip(0, h - 1)
    rgb = image[row, col, :3]
    return np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])


def mesh_bytes(mesh: trimesh.Trimesh, file_format: str, unit: str) -> bytes:
    """The file content of ``mesh`` in ``file_format``, free of timestamps and versions."""
    if file_format == "obj":
        text = trimesh.exchange.obj.export_obj(
            mesh, include_normals=False, include_color=False, include_texture=False,
            digits=_OBJ_DIGITS[unit], header="kgdata synthetic sample")
        return text.encode("utf-8")
    if file_format == "ply":
        return trimesh.exchange.ply.export_ply(mesh, encoding="binary", vertex_normal=False,
                                               include_attributes=False)
    if file_format == "stl":
        return trimesh.exchange.stl.export_stl(mesh)
    if file_format == "glb":
        return trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh), include_normals=False)
    raise ValueError(f"unknown mesh format {file_format!r}; known: {', '.join(FORMATS)}")


def _write_instance(out_dir: Path, category: str, k: int, index: int, seed: int) -> dict:
    """Write one messy instance; ``index`` (running over all instances) picks the mess."""
    name = f"{category}_{k:03d}"
    parts = generate_parts(category, unit_rng(seed, "samples", f"{category}/{k}"))
    whole = trimesh.util.concatenate(list(parts.values()))
    rng = unit_rng(seed, "samples/raw", f"{category}/{k}")
    file_format = FORMATS[index % len(FORMATS)]
    unit = tuple(UNITS)[index % len(UNITS)]
    up = ("y", "z")[(index // 4) % 2]
    yaw = rng.uniform(-np.pi, np.pi) if (index // 2) % 3 else 0.0
    shift = rng.uniform(-0.05, 0.05, 2) if index % 2 else np.zeros(2)
    transform = raw_transform(whole.vertices, yaw, up, unit, shift)

    split = category == SPLIT_CATEGORY and k == 0
    if split:
        file_format, layout = "obj", "parts"
        pieces = {f"{name}/{part}.obj": mesh for part, mesh in parts.items()}
    elif category == BARE_FILE_CATEGORY and k == 0:
        layout, pieces = "file", {f"{name}.{file_format}": whole}
    else:
        layout, pieces = "folder", {f"{name}/model.{file_format}": whole}
    # procedural appearance on the canonical mesh (NOCS-scaled for the UV mapping)
    diagonal = float(np.linalg.norm(whole.extents))
    look = procedural_appearance(whole.vertices / diagonal, whole.faces, category,
                                 unit_rng(seed, "samples/texture", f"{category}/{k}"),
                                 SAMPLE_TEXTURE_PX)
    texture = look.materials[0].texture
    roughness, metallic = look.materials[0].roughness, look.materials[0].metallic
    files, start = [], 0
    for rel, mesh in pieces.items():
        uv = look.uv[start:start + len(mesh.faces)]
        start += len(mesh.faces)
        raw = mesh.copy()
        raw.apply_transform(transform)
        path = Path("meshes", category, rel)
        if file_format == "obj":
            plain = split and path.stem == "cap"  # a second material: a plain MTL colour
            mtl_name = f"{path.stem}.mtl"
            data = textured_obj(raw, None if plain else uv, unit, mtl_name, "surface").encode()
            if plain:
                cap_rng = unit_rng(seed, "samples/texture", f"{category}/{k}/cap")
                r, g, b = bounded_albedo(cap_rng.uniform(0.05, 0.9, 3))
                mtl = f"newmtl surface\nKd {r:.4f} {g:.4f} {b:.4f}\nNs 40\n"
            else:
                texture_name = f"{path.stem}_texture.png"
                mtl = f"newmtl surface\nKd 1 1 1\nNs 20\nmap_Kd {texture_name}\n"
                write_bytes(out_dir / path.with_name(texture_name), _png(texture))
            write_bytes(out_dir / path.with_name(mtl_name), mtl.encode())
        elif file_format == "glb":
            data = trimesh.exchange.gltf.export_glb(trimesh.Scene(
                _corner_mesh(raw, uv, texture, roughness, metallic)), include_normals=False)
        elif file_format == "ply":
            raw.visual = trimesh.visual.ColorVisuals(raw, vertex_colors=_baked_colors(
                raw, uv, texture))
            data = trimesh.exchange.ply.export_ply(raw, encoding="binary", vertex_normal=False,
                                                   include_attributes=False)
        else:
            data = mesh_bytes(raw, file_format, unit)
        write_bytes(out_dir / path, data)
        files.append(path.as_posix())
    extents = whole.extents
    return {
        "category": category, "instance": name, "layout": layout, "files": files,
        "format": file_format, "units": unit, "unit_m": UNITS[unit], "up_axis": up,
        "yaw_deg": float(np.rad2deg(yaw)), "transform_canonical_to_file": transform,
        "extents_m": extents, "diagonal_m": float(np.linalg.norm(extents)),
        "faces": int(len(whole.faces)), "parts": sorted(parts) if split else None,
        "appearance": {"obj": "texture", "glb": "texture", "ply": "vertex_colors",
                       "stl": "none"}[file_format],
    }


def _write_background(out_dir: Path, name: str, seed: int) -> dict:
    frame = make_table_background(unit_rng(seed, "samples", f"backgrounds/{name}"))
    folder = Path("backgrounds", name)
    ok_c, color = cv2.imencode(".png", frame.color[:, :, ::-1])  # cv2 stores BGR
    ok_d, depth = cv2.imencode(".png", frame.depth)
    if not (ok_c and ok_d):
        raise RuntimeError("cv2 could not encode a PNG")
    write_bytes(out_dir / folder / "color.png", color.tobytes())
    write_bytes(out_dir / folder / "depth.png", depth.tobytes())
    write_json(out_dir / folder / "intrinsics.json", frame.intrinsics)
    write_json(out_dir / folder / "plane.json", frame.plane)
    files = ["color.png", "depth.png", "intrinsics.json", "plane.json"]
    return {"name": name, "files": [(folder / f).as_posix() for f in files]}


def write_samples(out_dir: str | Path, seed: int = 0, per_category: int = 3) -> dict:
    """Write the samples folder (meshes, one background, manifest) under ``out_dir``.

    Parameters
    ----------
    out_dir
        Destination; created if missing. Files already there under other names are kept.
    seed
        Seed of every generator involved: the same seed gives byte-identical files.
    per_category
        Instances per NOCS category (>= 1).

    Returns
    -------
    dict
        The manifest, as written to ``out_dir/manifest.json`` (paths relative to ``out_dir``).
    """
    if per_category < 1:
        raise ValueError(f"per_category must be >= 1, got {per_category}")
    out_dir = Path(out_dir)
    instances = [_write_instance(out_dir, category, k, c * per_category + k, seed)
                 for c, category in enumerate(CATEGORIES) for k in range(per_category)]
    manifest = {
        "generator": "kgdata.synth.samples.write_samples",
        "seed": int(seed), "per_category": int(per_category),
        "frames": {
            "canonical": "NOCS: y up, metres, origin at the tight bbox centre",
            "transform_canonical_to_file": "4x4, file_xyz = T @ [canonical_xyz_m, 1]",
        },
        "instances": instances,
        "backgrounds": [_write_background(out_dir, "table_000", seed)],
    }
    write_json(out_dir / "manifest.json", manifest)
    return manifest

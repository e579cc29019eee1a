"""Normalised object models: the output of ``kgdata normalize``.

Layout, one folder per instance::

    <out>/<category>/<instance>/
        model.obj    the mesh in the canonical NOCS frame: y up, centred at the tight bbox
                     centre, bbox diagonal 1; with the source's appearance (below)
        model.mtl    its materials, when the source had any appearance
        texture_<i>.png  the texture of material i (RGB or RGBA PNG), when it has one
        bbox.txt     NOCS layout: two rows "x y z", row 0 the max corner, row 1 the min corner
        points.npy   (N, 6) float32 [x, y, z, nx, ny, nz] surface points with unit normals in
                     the NOCS frame (area-weighted samples thinned by farthest point sampling)
        meta.json    provenance and metric information (below); written last, so its presence
                     marks a complete instance
    <out>/report.json  the run report of the last ``kgdata normalize``

``meta.json`` keys: ``format`` ("kgdata-model/1"), ``category``, ``class_id`` (NOCS id, 0 if
outside NOCS), ``instance``, ``source`` (``root``, ``files`` [{path, sha256}], ``ignored``
{path: reason}), ``units`` (``units``, ``scale_to_m``, ``source``: given | detected |
typical-size), ``metric_extents`` (m, canonical axes), ``metric_diagonal`` (m; the NOCS scale
``s`` of a pose sRT), ``raw_to_nocs`` (4x4: raw source coordinates to NOCS),
``orientation`` (``method``, ``rotation`` 3x3, ``score``, ``margin``), ``repairs``,
``watertight``, ``vertices``, ``faces``, ``points``, ``warnings``, ``input_hash`` (hash of the
source files and options; an unchanged instance is skipped on rerun), ``kgdata_version``.

Metric model points are ``nocs_points * metric_diagonal``.

Appearance (``meta.json`` ``appearance``: ``kind`` = texture | vertex_colors | material | unknown
| none, ``drawn``, ``unknown``, ``albedo_clamp``: :meth:`kgdata.mesh.appearance.Appearance.summary`;
and per material its colour, roughness, metallic and texture source/size). A model without
appearance has a plain ``model.obj`` (``v`` and ``f`` lines). Otherwise ``model.obj`` starts
with ``mtllib model.mtl``; ``v x y z`` lines keep the geometry's vertices in order (so a
geometry-only reader sees the same mesh), with ``v x y z r g b`` (colours in [0, 1]) when the
source had vertex colours; ``vt u v`` lines hold the UVs untouched by the NOCS transform
(OBJ convention: v = 0 at the bottom row of the image); faces keep their order, ``f a/ta b/tb
c/tc`` (``f a b c`` where a face has no UVs), preceded by ``usemtl <name>`` wherever the
material changes. ``model.mtl`` gives per material ``Kd`` (base colour, multiplied with the
texture), ``d`` (opacity), ``Ns`` (Phong exponent), ``Pr``/``Pm`` (PBR roughness, metallic) and
``map_Kd texture_<i>.png``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from kgdata.errors import InputError
from kgdata.io.atomic import write_bytes, write_json, write_npy, write_text
from kgdata.mesh.appearance import Appearance, Material, default_material

MODEL_FORMAT = "kgdata-model/1"
MODEL_FILES = ("model.obj", "bbox.txt", "points.npy", "meta.json")


@dataclass
class ModelRecord:
    """A normalised instance read back from disk.

    Attributes
    ----------
    path
        The instance folder.
    meta
        The parsed ``meta.json``.
    points
        (N, 6) float32 NOCS points with normals.
    bbox
        (2, 3) float64: row 0 max corner, row 1 min corner.
    """

    path: Path
    meta: dict[str, Any]
    points: np.ndarray
    bbox: np.ndarray

    @property
    def metric_diagonal(self) -> float:
        """The instance's metric bbox diagonal in metres."""
        return float(self.meta["metric_diagonal"])

    def mesh(self) -> trimesh.Trimesh:
        """The NOCS-frame mesh from ``model.obj`` (geometry only, vertices in file order)."""
        if self.meta.get("appearance", {}).get("kind", "none") == "none":
            return trimesh.load(self.path / "model.obj", process=False, force="mesh")
        vertices, faces, _ = read_obj(self.path / "model.obj")
        return trimesh.Trimesh(vertices, faces, process=False)

    def appearance(self) -> Appearance:
        """The model's appearance, aligned with :meth:`mesh`'s faces."""
        return read_appearance(self.path)


def format_bbox(vertices: np.ndarray) -> str:
    """``bbox.txt`` text for (V, 3) vertices: max corner then min corner, 18 significant digits."""
    rows = [vertices.max(axis=0), vertices.min(axis=0)]
    return "".join(" ".join(f"{v:.18e}" for v in row) + "\n" for row in rows)


def _rows(prefix: str, values: np.ndarray, fmt: str) -> str:
    if len(values) == 0:
        return ""
    if fmt.count("%") == 1:
        fmt = " ".join([fmt] * values.shape[1])
    line = prefix + " " + fmt + "\n"
    return "".join(line % tuple(row) for row in values.tolist())


def appearance_files(vertices: np.ndarray, faces: np.ndarray, appearance: Appearance,
                     ) -> tuple[str, str, dict[str, np.ndarray]]:
    """``model.obj`` text, ``model.mtl`` text and the textures {file name: (H, W, 3|4) uint8
    RGB(A)} of a mesh with appearance (layout in the module docstring)."""
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    parts = ["mtllib model.mtl\n"]
    if appearance.colors is not None:
        colors = np.ones((len(vertices), 3))
        colors[faces.ravel()] = appearance.colors.reshape(-1, 4)[:, :3] / 255.0
        parts.append(_rows("v", np.hstack([vertices, colors]), "%.8f %.8f %.8f %.4f %.4f %.4f"))
    else:
        parts.append(_rows("v", vertices, "%.8f"))
    corner_uv = None
    if appearance.uv is not None:
        has_uv = np.isfinite(appearance.uv[:, 0, 0])
        flat = np.round(appearance.uv[has_uv].reshape(-1, 2).astype(np.float64), 7)
        unique, inverse = np.unique(flat, axis=0, return_inverse=True)
        corner_uv = np.full((len(faces), 3), -1, np.int64)
        corner_uv[has_uv] = inverse.reshape(-1, 3)
        parts.append(_rows("vt", unique, "%.7f"))
    names = [f"{i}_{_safe_name(m.name)}" for i, m in enumerate(appearance.materials)]
    lines, current = [], None
    for index in range(len(faces)):
        material = int(appearance.face_material[index])
        if material != current:
            lines.append(f"usemtl {names[material]}\n")
            current = material
        a, b, c = faces[index] + 1
        if corner_uv is not None and corner_uv[index, 0] >= 0:
            ta, tb, tc = corner_uv[index] + 1
            lines.append(f"f {a}/{ta} {b}/{tb} {c}/{tc}\n")
        else:
            lines.append(f"f {a} {b} {c}\n")
    parts.append("".join(lines))
    mtl, textures = [], {}
    for index, (name, material) in enumerate(zip(names, appearance.materials, strict=True)):
        r, g, b, alpha = (float(x) for x in material.color)
        exponent = 2.0 / max(material.roughness, 0.05) ** 4 - 2.0
        mtl.append(f"newmtl {name}\nKd {r:.6f} {g:.6f} {b:.6f}\nd {alpha:.6f}\n"
                   f"Ns {exponent:.4f}\nPr {material.roughness:.6f}\n"
                   f"Pm {material.metallic:.6f}\n")
        if material.texture is not None:
            file = f"texture_{index}.png"
            textures[file] = material.texture
            mtl.append(f"map_Kd {file}\n")
        mtl.append("\n")
    return "".join(parts), "".join(mtl), textures


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name))[:64] or "material"


def write_model(folder: Path, mesh: trimesh.Trimesh, points: np.ndarray, meta: dict,
                appearance: Appearance | None = None) -> None:
    """Write one normalised instance; ``meta.json`` goes last as the completion marker.

    ``appearance`` (aligned with ``mesh.faces``) adds ``model.mtl`` and textures; without it,
    or when its kind is ``none``, ``model.obj`` holds the geometry only.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "meta.json").unlink(missing_ok=True)  # the instance is incomplete until rewritten
    if appearance is None or appearance.kind == "none":
        obj_text = trimesh.exchange.obj.export_obj(
            mesh, include_normals=False, include_color=False, include_texture=False, digits=8,
            header=None)
        (folder / "model.mtl").unlink(missing_ok=True)
    else:
        obj_text, mtl_text, textures = appearance_files(mesh.vertices, mesh.faces, appearance)
        for file, image in textures.items():
            bgr = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA if image.shape[2] == 4
                               else cv2.COLOR_RGB2BGR)
            ok, encoded = cv2.imencode(".png", bgr)
            if not ok:
                raise RuntimeError(f"cv2 could not encode {file}")
            write_bytes(folder / file, encoded.tobytes())
        write_text(folder / "model.mtl", mtl_text)
    write_text(folder / "model.obj", obj_text)
    write_text(folder / "bbox.txt", format_bbox(np.asarray(mesh.vertices)))
    write_npy(folder / "points.npy", np.asarray(points, dtype=np.float32))
    write_json(folder / "meta.json", meta)


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Parse a triangle OBJ as kgdata writes it.

    Returns
    -------
    vertices
        (V, 3) float64 positions in file order.
    faces
        (F, 3) int64 vertex indices in file order.
    extra
        ``colors`` (V, 3) float64 or None, ``uv`` (F, 3, 2) float32 or None (NaN where a face
        has none), ``face_material`` (F,) names, ``mtllib`` name or None.
    """
    vertices, colors, texcoords = [], [], []
    faces, face_uv, face_material = [], [], []
    material, mtllib = None, None
    try:
        text = Path(path).read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be read ({exc})") from None
    for line in text.splitlines():
        if line.startswith("v "):
            values = line.split()[1:]
            vertices.append(values[:3])
            if len(values) >= 6:
                colors.append(values[3:6])
        elif line.startswith("vt "):
            texcoords.append(line.split()[1:3])
        elif line.startswith("f "):
            corners = [c.split("/") for c in line.split()[1:4]]
            faces.append([c[0] for c in corners])
            face_uv.append([c[1] if len(c) > 1 and c[1] else "0" for c in corners])
            face_material.append(material)
        elif line.startswith("usemtl "):
            material = line[7:].strip()
        elif line.startswith("mtllib "):
            mtllib = line[7:].strip()
    if not vertices or not faces:
        raise InputError(path, "no vertices or faces")
    vertices_a = np.asarray(vertices, np.float64)
    faces_a = np.asarray(faces, np.int64) - 1
    uv = None
    if texcoords:
        table = np.vstack([np.full((1, 2), np.nan), np.asarray(texcoords, np.float64)])
        uv = table[np.asarray(face_uv, np.int64)].astype(np.float32)
    extra = {"colors": np.asarray(colors, np.float64) if len(colors) == len(vertices) else None,
             "uv": uv, "face_material": face_material, "mtllib": mtllib}
    return vertices_a, faces_a, extra


def read_mtl(path: Path) -> dict[str, Material]:
    """Materials of an MTL file by name (textures loaded; unreadable ones left out)."""
    materials: dict[str, Material] = {}
    current = None
    for raw in Path(path).read_text("utf-8", "replace").splitlines():
        parts = raw.strip().split()
        if not parts:
            continue
        key, values = parts[0], parts[1:]
        if key == "newmtl":
            current = Material(" ".join(values), np.ones(4))
            materials[current.name] = current
        elif current is None:
            continue
        elif key == "Kd":
            current.color[:3] = [float(v) for v in values[:3]]
        elif key == "d":
            current.color[3] = float(values[0])
        elif key == "Pr":
            current.roughness = float(values[0])
        elif key == "Pm":
            current.metallic = float(values[0])
        elif key == "map_Kd":
            image = cv2.imread(str(Path(path).parent / values[-1]), cv2.IMREAD_UNCHANGED)
            if image is not None:
                code = cv2.COLOR_BGRA2RGBA if image.ndim == 3 and image.shape[2] == 4 else (
                    cv2.COLOR_BGR2RGB if image.ndim == 3 else cv2.COLOR_GRAY2RGB)
                current.texture = cv2.cvtColor(image, code)
                current.source_texture = values[-1]
    return materials


def read_appearance(folder: Path) -> Appearance:
    """The appearance of a normalised model, aligned with its ``model.obj`` faces."""
    folder = Path(folder)
    vertices, faces, extra = read_obj(folder / "model.obj")
    if extra["mtllib"] is None or not (folder / extra["mtllib"]).is_file():
        return Appearance([default_material()], np.zeros(len(faces), np.int32))
    by_name = read_mtl(folder / extra["mtllib"])
    names = list(by_name)
    index = {name: i for i, name in enumerate(names)}
    materials = [by_name[n] for n in names] or [default_material()]
    face_material = np.array([index.get(m, 0) for m in extra["face_material"]], np.int32)
    colors = None
    if extra["colors"] is not None:
        rgb = np.round(extra["colors"][faces] * 255.0).clip(0, 255).astype(np.uint8)
        colors = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    return Appearance(materials, face_material, extra["uv"], colors)


def read_meta(folder: Path) -> dict[str, Any] | None:
    """The ``meta.json`` of a complete instance folder, or ``None`` when it is not complete."""
    folder = Path(folder)
    if not all((folder / name).is_file() for name in MODEL_FILES):
        return None
    try:
        return json.loads((folder / "meta.json").read_text("utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def read_model(folder: Path) -> ModelRecord:
    """Read a normalised instance folder.

    Raises
    ------
    InputError
        A file is missing, or ``points.npy`` is not an (N, 6) finite float array.
    """
    folder = Path(folder)
    meta = read_meta(folder)
    if meta is None:
        raise InputError(folder, "not a complete normalised model (model.obj, bbox.txt, "
                         "points.npy and meta.json are needed)")
    try:
        points = np.load(folder / "points.npy", allow_pickle=False)
    except Exception as exc:
        raise InputError(folder / "points.npy", f"cannot be read ({exc})") from None
    if points.ndim != 2 or points.shape[1] != 6 or not np.isfinite(points).all():
        raise InputError(folder / "points.npy",
                         f"expected finite (N, 6) points with normals, got {points.shape}")
    bbox = np.loadtxt(folder / "bbox.txt").reshape(2, 3)
    return ModelRecord(path=folder, meta=meta, points=points, bbox=bbox)


def list_models(root: Path) -> list[Path]:
    """Complete instance folders under ``root`` (``<category>/<instance>``), sorted."""
    root = Path(root)
    return sorted(p.parent for p in root.glob("*/*/meta.json") if read_meta(p.parent))

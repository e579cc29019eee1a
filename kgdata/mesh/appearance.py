"""The appearance of a source mesh: UVs, texture images, material colours and vertex colours.

Geometry is loaded by :mod:`kgdata.mesh.load` and repaired by :mod:`kgdata.mesh.repair`, which
merges vertices and drops faces; appearance is loaded from the same files separately (trimesh
with materials) and carried over onto the repaired faces by matching each repaired face to the
source face with the nearest centroid and each of its corners to the nearest source corner, so
per-corner UVs and colours survive any merge, reordering or winding fix.

Conventions: UVs are OBJ-style (``v = 0`` at the bottom row of the image; trimesh converts
glTF's top-left origin on load); texture images are (H, W, 3|4) uint8 RGB(A) with row 0 the
top row; colours are in [0, 1] display (sRGB-encoded) values, used as they are by the shading.

Problems with textures never fail an instance: a missing, corrupt or unsupported texture file
leaves its material without a texture, a texture over ``TEXTURE_MAX_PX`` on a side is downscaled
to ``TEXTURE_FALLBACK_PX``, UVs outside [0, 1] repeat; each case is a warning naming the file.

Provenance. An appearance that carries no information is ``unknown`` (:attr:`Appearance.kind`),
and the render stage draws the category's procedural materials for it (``textures = "auto"``):

- a material whose texture is named but cannot be used (missing, unsupported, undecodable);
- a material without a texture whose colour is an exporter's default grey (``DEFAULT_GREYS``:
  MTL/glTF white, Blender's 0.8 and 0.64, trimesh's 0.4, kgdata's 0.6) or that has no ``Kd``;
- a material whose colour is not a number or lies outside [0, 1] (trimesh would clip or zero it);
- a vertex-colour set whose colours are all equal (within ``CONSTANT_COLOR_LEVELS``).

Albedo. Known appearance keeps its colours, but every albedo the renderer draws (material colour
times texel, material colour alone, vertex colour) is moved into
:data:`kgdata.color.ALBEDO_BOUNDS` by :func:`kgdata.color.bounded_albedo` (the bound and why it
is on the linear luminance are documented there): :func:`clamp_albedo`. The procedural
materials (:mod:`kgdata.render.textures`) are drawn through the same bound; a texel moves only
when it lies more than half an 8-bit level outside the bounds, so textures drawn within them
come through unchanged.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
from PIL import Image, UnidentifiedImageError
from scipy.spatial import cKDTree

from kgdata.color import ALBEDO_BOUNDS, LUMA, bounded_albedo, to_display, to_linear

#: Textures larger than this on a side are downscaled (GPU limits, memory).
TEXTURE_MAX_PX = 8192
#: The long side a too-large texture is downscaled to.
TEXTURE_FALLBACK_PX = 4096
#: Image suffixes a texture file may have.
TEXTURE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tga", ".tif", ".tiff"})
_MAP_KD = re.compile(r"^\s*map_Kd\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", re.M)
#: Grey levels exporters write as a material colour when none was chosen: MTL and glTF white,
#: Blender 2.8+'s 0.8, Blender 2.7's 0.64 (0.8 x 0.8 intensity), kgdata's 0.6, trimesh's 0.4.
DEFAULT_GREYS = (1.0, 0.8, 0.64, 0.6, 0.4)
#: Largest spread (8-bit levels, per channel) of a vertex-colour set that counts as one colour.
CONSTANT_COLOR_LEVELS = 2


@dataclass
class Material:
    """One material of a mesh.

    Attributes
    ----------
    name
        Material name (as written to ``model.mtl``).
    color
        (4,) float64 RGBA in [0, 1]: the base colour, multiplied with the texture when there
        is one (MTL ``Kd``, glTF ``baseColorFactor``).
    texture
        (H, W, 3|4) uint8 RGB(A) image, row 0 on top, or ``None``.
    roughness, metallic
        PBR parameters in [0, 1].
    source_texture
        Name of the texture in the source (file name or ``embedded``), for ``meta.json``.
    unknown
        Why the source's material carries no information, found while reading it (a texture
        named but unusable, a colour that is not a valid albedo), naming the file; ``None``
        when nothing was found (the colour rules of :meth:`Appearance.unknown_reasons` still
        apply).
    """

    name: str
    color: np.ndarray
    texture: np.ndarray | None = None
    roughness: float = 0.6
    metallic: float = 0.0
    source_texture: str | None = None
    unknown: str | None = None


@dataclass
class Appearance:
    """Appearance aligned with a mesh's faces.

    Attributes
    ----------
    materials
        The materials (at least one).
    face_material
        (F,) int32 material index per face.
    uv
        (F, 3, 2) float32 per-corner UVs, or ``None``; NaN rows for faces without UVs.
    colors
        (F, 3, 4) uint8 per-corner RGBA vertex colours, or ``None``.
    warnings
        What went wrong while reading it (files named).
    clamped
        What :func:`clamp_albedo` moved into ``ALBEDO_BOUNDS`` (``materials``, ``texels``,
        ``atlas_texels``, ``vertex_colors``: counts), or ``None`` when it was not applied.
    """

    materials: list[Material]
    face_material: np.ndarray
    uv: np.ndarray | None = None
    colors: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)
    clamped: dict[str, int] | None = None

    def _used(self) -> list[Material]:
        used = np.unique(self.face_material)
        return [self.materials[i] for i in used if 0 <= i < len(self.materials)]

    def unknown_reasons(self) -> list[str]:
        """Why each material or colour set that faces use carries no information (module
        docstring), empty when all of them do (or there is no appearance at all)."""
        reasons = []
        for material in self._used():
            if material.unknown:
                reasons.append(material.unknown)
            elif (material.texture is None and self.colors is None
                  and material.source_texture != "default" and is_default_grey(material.color)):
                reasons.append(f"material {material.name} has the default colour "
                               f"{_rgb_text(material.color)} and no texture")
        if self.colors is not None and constant_colors(self.colors):
            rgb = " ".join(str(int(c)) for c in self.colors[0, 0, :3])
            reasons.append(f"every vertex colour is {rgb}")
        return reasons

    @property
    def kind(self) -> str:
        """``texture``, ``vertex_colors``, ``material`` (colours only), ``unknown`` (what there
        is carries no information: :meth:`unknown_reasons`) or ``none``."""
        used = self._used()
        if self.uv is not None and any(m.texture is not None for m in used):
            return "texture"
        if self.colors is not None:
            return "unknown" if constant_colors(self.colors) else "vertex_colors"
        reasons = self.unknown_reasons()
        if len(reasons) < sum(m.source_texture != "default" for m in used):
            return "material"
        return "unknown" if reasons else "none"

    def summary(self) -> dict:
        """The ``appearance`` record of ``meta.json``: ``kind``; ``unknown`` (the reasons) and
        ``drawn`` (what ``textures = "auto"`` renders: ``source`` or ``procedural``); the
        ``albedo_clamp`` counts when the clamp ran; per material its colour, roughness, metallic
        and texture; the UV range."""
        kind = self.kind
        record = {"kind": kind, "drawn": "procedural" if kind in ("unknown", "none")
                  else "source"}
        if kind == "unknown":
            record["unknown"] = self.unknown_reasons()
        if self.clamped is not None:
            record["albedo_clamp"] = {"bounds": list(ALBEDO_BOUNDS),
                                      "of": "linear luminance", **self.clamped}
        record["materials"] = [
            {"name": m.name, "color": [round(float(c), 4) for c in m.color],
             "roughness": round(float(m.roughness), 4), "metallic": round(float(m.metallic), 4),
             "texture": (None if m.texture is None else
                         {"source": m.source_texture,
                          "size": [int(m.texture.shape[1]), int(m.texture.shape[0])]})}
            for m in self.materials]
        if self.uv is not None:
            finite = self.uv[np.isfinite(self.uv[:, 0, 0])]
            if len(finite):
                record["uv_range"] = [float(finite.min()), float(finite.max())]
        return record


def is_default_grey(color: np.ndarray) -> bool:
    """Whether an RGB(A) colour in [0, 1] is one of ``DEFAULT_GREYS`` (within an 8-bit level)."""
    rgb = np.asarray(color, float)[:3]
    return bool(np.ptp(rgb) <= 1 / 255 and np.abs(np.asarray(DEFAULT_GREYS) - rgb.mean()).min()
                <= 1 / 255)


def constant_colors(colors: np.ndarray) -> bool:
    """Whether (..., 4) uint8 vertex colours are one colour (``CONSTANT_COLOR_LEVELS``)."""
    rgb = np.asarray(colors).reshape(-1, np.asarray(colors).shape[-1])[:, :3].astype(np.int16)
    return bool(len(rgb) and (np.ptp(rgb, axis=0) <= CONSTANT_COLOR_LEVELS).all())


# --- albedo bounds ---------------------------------------------------------------------------

def _distinct(packed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct values of (N,) int32 24-bit colours and each one's index among them."""
    if len(packed) < 1 << 20:
        unique, inverse = np.unique(packed, return_inverse=True)
        return unique, inverse.ravel()
    present = np.zeros(1 << 24, bool)  # a table beats sorting a large texture
    present[packed] = True
    unique = np.flatnonzero(present).astype(np.int32)
    lookup = np.zeros(1 << 24, np.int32)
    lookup[unique] = np.arange(len(unique), dtype=np.int32)
    return unique, lookup[packed]


def _clamp_levels(values: np.ndarray, factor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) uint8 colours times (3,) ``factor`` (sRGB-encoded), clamped: (N, 3) uint8 and
    (N,) changed.

    Only colours whose linear luminance lies more than half an 8-bit level outside
    ``ALBEDO_BOUNDS`` move (each distinct colour computed once: textures repeat theirs).
    """
    packed = (values[:, 0].astype(np.int32) << 16) | (values[:, 1].astype(np.int32) << 8) \
        | values[:, 2]
    unique, inverse = _distinct(packed)
    levels = np.stack([unique >> 16, (unique >> 8) & 255, unique & 255], axis=1)
    albedo = levels / 255.0 * factor
    luminance = to_linear(albedo) @ LUMA
    bounds = to_linear(np.array([-0.5, 0.5]) / 255.0 + to_display(np.array(ALBEDO_BOUNDS)))
    outside = (luminance < bounds[0]) | (luminance > bounds[1])
    moved = levels.astype(np.uint8)
    moved[outside] = np.round(bounded_albedo(albedo[outside]) * 255.0).astype(np.uint8)
    changed = outside & (moved != levels).any(axis=1)
    return moved[inverse], changed[inverse]


def uv_coverage(uv: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the texels of an (H, W) texture under (N, 3, 2) UV triangles (OBJ
    convention; NaN rows skipped; each triangle shifted into [0, 1] by the floor of its
    centroid, as the repeat wrap draws it)."""
    mask = np.zeros(shape, np.uint8)
    if uv is None:
        return mask.astype(bool)
    uv = np.asarray(uv, np.float64)
    uv = uv[np.isfinite(uv).all(axis=(1, 2))]
    uv = uv - np.floor(uv.mean(axis=1, keepdims=True))
    height, width = shape
    corners = np.stack([uv[..., 0] * width, (1.0 - uv[..., 1]) * height], axis=-1)
    for triangle in np.round(corners * 16).astype(np.int32):  # 4 fractional bits
        cv2.fillConvexPoly(mask, triangle, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def clamp_albedo(appearance: Appearance) -> Appearance:
    """The appearance with every albedo it draws moved into ``ALBEDO_BOUNDS``, counts in
    :attr:`Appearance.clamped`.

    A textured material's colour multiplies its texels; where that moves any texel, the colour
    is multiplied into the texture (and becomes white) so the bound holds for what is drawn.
    Alpha is kept. The input is not modified. ``texels`` counts the moved texels the mesh's UV
    triangles cover, ``atlas_texels`` those outside them (a texture atlas's unused background,
    often black: moved too, so that filtering does not bleed it into the surface).
    """
    counts = {"materials": 0, "texels": 0, "atlas_texels": 0, "vertex_colors": 0}
    materials = []
    for index, material in enumerate(appearance.materials):
        color = np.asarray(material.color, float).copy()
        texture = material.texture
        if texture is not None:
            rgb = texture[..., :3].reshape(-1, 3)
            clamped, changed = _clamp_levels(rgb, color[:3])
            if changed.any():
                if (color[:3] != 1.0).any():  # fold the colour into the texels, then clamp
                    folded = np.round(np.clip(rgb / 255.0 * color[:3], 0.0, 1.0) * 255.0)
                    clamped, _ = _clamp_levels(folded.astype(np.uint8), np.ones(3))
                    color[:3] = 1.0
                texture = texture.copy()
                texture[..., :3] = clamped.reshape(texture.shape[:2] + (3,))
                uv = None if appearance.uv is None else appearance.uv[
                    appearance.face_material == index]
                covered = uv_coverage(uv, texture.shape[:2]).ravel()
                counts["texels"] += int((changed & covered).sum())
                counts["atlas_texels"] += int((changed & ~covered).sum())
        elif appearance.colors is None:
            moved = bounded_albedo(color[:3])
            if np.abs(moved - color[:3]).max() > 0.5 / 255.0:
                color[:3] = moved
                counts["materials"] += 1
        materials.append(Material(material.name, color, texture, material.roughness,
                                  material.metallic, material.source_texture, material.unknown))
    colors = appearance.colors
    if colors is not None:
        rgb = colors[..., :3].reshape(-1, 3)
        clamped, changed = _clamp_levels(rgb, np.ones(3))
        colors = colors.copy()
        colors[..., :3] = clamped.reshape(colors.shape[:-1] + (3,))
        counts["vertex_colors"] = int(changed.sum())
    return Appearance(materials, appearance.face_material, appearance.uv, colors,
                      list(appearance.warnings), counts)


def default_material() -> Material:
    """The material of a mesh without any appearance (mid grey, marked ``default``)."""
    return Material("default", np.array([0.6, 0.6, 0.6, 1.0]), source_texture="default")


def no_appearance(faces: int) -> Appearance:
    """An :class:`Appearance` saying that the mesh has none."""
    return Appearance([default_material()], np.zeros(faces, np.int32))


# --- texture files ---------------------------------------------------------------------------

def check_texture_file(path: Path) -> tuple[bool, str | None]:
    """Whether a texture file can be used, and if not (or only downscaled) why.

    Returns ``(usable, reason)``: missing, unsupported format and undecodable files are not
    usable; a file over ``TEXTURE_MAX_PX`` is usable with a reason (it is downscaled).
    """
    path = Path(path)
    if not path.is_file():
        return False, f"texture {path.name} is missing"
    if path.suffix.lower() not in TEXTURE_SUFFIXES:
        return False, f"texture {path.name} has an unsupported format ({path.suffix})"
    try:
        with Image.open(path) as image:
            width, height = image.size
            if max(width, height) <= TEXTURE_MAX_PX:
                image.load()
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as exc:
        return False, f"texture {path.name} cannot be decoded ({type(exc).__name__})"
    if max(width, height) > TEXTURE_MAX_PX:
        return True, (f"texture {path.name} is {width}x{height} (over {TEXTURE_MAX_PX} px); "
                      f"downscaled to {TEXTURE_FALLBACK_PX} px on its long side")
    return True, None


@dataclass(frozen=True)
class MtlMaterial:
    """A material as an OBJ's material library writes it (before trimesh reads it).

    ``kd``: the ``Kd`` values as written (NaN where one is not a number), ``None`` without a
    ``Kd`` line; ``texture``: the ``map_Kd`` name or ``None``; ``file``: the ``.mtl`` file.
    """

    file: Path
    kd: tuple[float, ...] | None
    texture: str | None


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def mtl_library_names(path: Path) -> list[str]:
    """The material libraries an OBJ names (``mtllib`` lines of its first 64 KiB, as written);
    none for an unreadable file."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(1 << 16).decode("utf-8", "replace")
    except OSError:
        return []
    return re.findall(r"^mtllib\s+(.+?)\s*$", head, flags=re.M)


def obj_materials(path: Path, libraries: list[str] | None = None) -> dict[str, MtlMaterial]:
    """The materials of an OBJ's material libraries by name (unreadable libraries left out);
    ``libraries``: its :func:`mtl_library_names`, when the caller has read them already."""
    found: dict[str, MtlMaterial] = {}
    for mtl_name in mtl_library_names(path) if libraries is None else libraries:
        mtl_path = path.parent / mtl_name
        try:
            text = mtl_path.read_text("utf-8", "replace")
        except OSError:
            continue
        name, kd, texture = None, None, None
        for line in text.splitlines() + ["newmtl"]:
            parts = line.split()
            if parts and parts[0] == "newmtl":
                if name is not None:
                    found[name] = MtlMaterial(mtl_path, kd, texture)
                name, kd, texture = " ".join(parts[1:]), None, None
            elif parts and parts[0] == "Kd":
                kd = tuple(_number(v) for v in parts[1:4])
            elif match := _MAP_KD.match(line):
                texture = match.group(1)
    return found


def missing_textures(path: Path) -> list[str]:
    """What an OBJ's appearance needs and lacks: the material libraries it names that do not
    exist and the ``map_Kd`` textures of those it has that do not (sorted names)."""
    if path.suffix.lower() != ".obj":
        return []
    libraries = mtl_library_names(path)
    missing = {name for name in libraries if not (path.parent / name).is_file()}
    missing |= {name for name, file in texture_paths(obj_materials(path, libraries)).items()
                if not file.is_file()}
    return sorted(missing)


def obj_texture_files(path: Path) -> dict[str, Path]:
    """``map_Kd`` names of an OBJ's material libraries and the files they point to."""
    return texture_paths(obj_materials(path))


def texture_paths(materials: dict[str, MtlMaterial]) -> dict[str, Path]:
    """``map_Kd`` names of parsed MTL materials (:func:`obj_materials`) and their files."""
    return {m.texture: m.file.parent / m.texture for m in materials.values()
            if m.texture is not None}


def mtl_unknown(name: str, record: MtlMaterial, texture_failed: str | None) -> str | None:
    """Why an MTL material carries no information (module docstring), naming the file, or
    ``None``; ``texture_failed`` says what went wrong with its ``map_Kd`` texture, if it did."""
    where = f"{record.file.name}: material {name}"
    if record.kd is not None and (len(record.kd) < 3 or not np.isfinite(record.kd).all()
                                  or min(record.kd) < 0.0 or max(record.kd) > 1.0):
        return f"{where} has Kd {_rgb_text(record.kd)}, not an albedo in [0, 1]"
    if texture_failed:
        return f"{where}: {texture_failed}"
    if record.texture is None and record.kd is None:
        return f"{where} has neither a colour (Kd) nor a texture"
    if record.texture is None and is_default_grey(np.asarray(record.kd)):
        return f"{where} has the default colour {_rgb_text(record.kd)} and no texture"
    return None


def _rgb_text(color) -> str:
    return " ".join(f"{float(c):.4g}" for c in np.asarray(color)[:3])


def _image_array(image, name: str, warnings: list[str]) -> np.ndarray | None:
    """A PIL image as (H, W, 3|4) uint8, downscaled when too large."""
    if image is None:
        return None
    try:
        mode = "RGBA" if image.mode in ("RGBA", "LA", "P") and "A" in image.getbands() else "RGB"
        array = np.asarray(image.convert(mode))
    except Exception as exc:  # a lazily decoded image that fails now
        warnings.append(f"texture {name} cannot be decoded ({type(exc).__name__}); the "
                        "appearance is unknown")
        return None
    long_side = max(array.shape[:2])
    if long_side > TEXTURE_MAX_PX:
        scale = TEXTURE_FALLBACK_PX / long_side
        size = (max(1, round(array.shape[1] * scale)), max(1, round(array.shape[0] * scale)))
        array = cv2.resize(array, size, interpolation=cv2.INTER_AREA)
    if mode == "RGBA" and (array[..., 3] == 255).all():
        array = array[..., :3]
    return np.ascontiguousarray(array)


def _color(value, default=(1.0, 1.0, 1.0, 1.0)) -> np.ndarray:
    if value is None:
        return np.array(default, float)
    value = np.asarray(value, float).ravel()
    if value.max() > 1.0 or np.asarray(value).dtype.kind in "ui":
        value = value / 255.0
    if len(value) == 3:
        value = np.append(value, 1.0)
    return np.clip(value[:4], 0.0, 1.0)


def _material(visual, name: str, texture_name: str | None, usable: bool,
              warnings: list[str], record: MtlMaterial | None = None) -> Material:
    """A :class:`Material` from a trimesh material (simple or PBR); ``record``: the MTL's own
    record of it (a textured material without ``Kd`` shows its texture as it is, not times
    the 0.4 grey trimesh assumes)."""
    material = getattr(visual, "material", None)
    if isinstance(material, trimesh.visual.material.PBRMaterial):
        image = material.baseColorTexture
        color = _color(material.baseColorFactor)
        roughness = material.roughnessFactor
        metallic = material.metallicFactor
        roughness = 1.0 if roughness is None else float(roughness)
        metallic = 0.0 if metallic is None else float(metallic)  # scans rarely mean metal
    elif isinstance(material, trimesh.visual.material.SimpleMaterial):
        image = material.image
        color = _color(material.diffuse)
        glossiness = float(material.glossiness) if material.glossiness is not None else 10.0
        roughness = float((2.0 / (max(glossiness, 0.0) + 2.0)) ** 0.25)
        metallic = 0.0
    else:
        return default_material()
    texture = _image_array(image, texture_name or "embedded", warnings) if usable else None
    if record is not None and record.kd is None and texture is not None:
        color[:3] = 1.0
    return Material(name, color, texture, float(np.clip(roughness, 0.0, 1.0)),
                    float(np.clip(metallic, 0.0, 1.0)),
                    (texture_name or "embedded") if texture is not None else None)


@dataclass
class SourceAppearance:
    """Appearance of one source file before it is carried onto the repaired mesh.

    corners: (F, 3, 3) float64 source-coordinate corner positions, aligned with ``appearance``.
    """

    corners: np.ndarray
    appearance: Appearance


def load_appearance(path: Path) -> SourceAppearance | None:
    """Appearance of one mesh file, in the file's coordinates; ``None`` when unreadable.

    Scenes are flattened with their node transforms, as for the geometry; each geometry keeps
    its own material (multi-material meshes keep their materials).
    """
    path = Path(path)
    warnings: list[str] = []
    is_obj = path.suffix.lower() == ".obj"
    libraries = mtl_library_names(path) if is_obj else []
    mtl_records = obj_materials(path, libraries)
    texture_files = texture_paths(mtl_records)
    has_mtl = bool(libraries)
    failures = {}  # map_Kd name -> why its texture cannot be used
    for name, file in texture_files.items():
        usable, reason = check_texture_file(file)
        if not usable:
            failures[name] = reason
        if reason and file.is_file():  # missing ones are reported by the loader
            warnings.append(f"{path.name}: {reason}"
                            + ("" if usable else "; the appearance is unknown"))
    trimesh_logger = logging.getLogger("trimesh")
    level = trimesh_logger.level
    trimesh_logger.setLevel(logging.ERROR)
    try:
        loaded = trimesh.load(path, process=False)
    except Exception:
        return None
    finally:
        trimesh_logger.setLevel(level)
    if isinstance(loaded, trimesh.Scene):
        geometries = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
    else:
        geometries = [loaded] if isinstance(loaded, trimesh.Trimesh) else []
    geometries = [g for g in geometries if len(g.faces)]
    if not geometries:
        return None
    materials, corners, face_material, uvs, colors = [], [], [], [], []
    any_uv = any_color = False
    for index, geometry in enumerate(geometries):
        faces = np.asarray(geometry.faces)
        corners.append(np.asarray(geometry.vertices, float)[faces])
        visual = geometry.visual
        uv = None
        color = None
        if isinstance(visual, trimesh.visual.texture.TextureVisuals):
            texture_name = None
            mat = visual.material
            if isinstance(mat, trimesh.visual.material.SimpleMaterial) and texture_files:
                texture_name = _texture_name_of(mat, texture_files)
            usable = texture_name not in failures
            name = getattr(visual.material, "name", None) or f"material_{index}"
            if is_obj and not has_mtl:
                material = default_material()  # trimesh's stand-in material, not the file's
            else:
                record = mtl_records.get(name)
                material = _material(visual, name, texture_name, usable, warnings, record)
                texture = record.texture if record is not None else texture_name
                failed = None
                if texture is not None and material.texture is None:
                    failed = failures.get(texture, f"texture {texture} cannot be decoded")
                material.unknown = (mtl_unknown(name, record, failed) if record is not None
                                    else failed and f"{path.name}: {failed}")
            if visual.uv is not None and len(visual.uv) == len(geometry.vertices):
                uv = np.asarray(visual.uv, np.float32)[faces]
        elif isinstance(visual, trimesh.visual.color.ColorVisuals) and visual.kind is not None:
            material = Material(f"material_{index}", np.ones(4), source_texture=None)
            if visual.kind == "vertex":
                color = np.asarray(visual.vertex_colors, np.uint8)[faces]
            else:
                color = np.repeat(np.asarray(visual.face_colors, np.uint8)[:, None], 3, axis=1)
        else:
            material = default_material()
        materials.append(material)
        face_material.append(np.full(len(faces), index, np.int32))
        any_uv |= uv is not None and material.texture is not None
        any_color |= color is not None
        uvs.append(uv if uv is not None else np.full((len(faces), 3, 2), np.nan, np.float32))
        colors.append(color if color is not None else np.full((len(faces), 3, 4), 255, np.uint8))
    appearance = Appearance(materials, np.concatenate(face_material),
                            np.concatenate(uvs) if any_uv else None,
                            np.concatenate(colors) if any_color else None, warnings)
    if appearance.uv is not None:
        finite = appearance.uv[np.isfinite(appearance.uv[:, 0, 0])]
        if len(finite) and (finite.min() < -1e-3 or finite.max() > 1.001):
            warnings.append(f"{path.name}: UVs outside [0, 1] ({finite.min():.3f} .. "
                            f"{finite.max():.3f}); the textures repeat")
    return SourceAppearance(np.concatenate(corners), appearance)


def _texture_name_of(material, texture_files: dict[str, Path]) -> str | None:
    """Which ``map_Kd`` name a trimesh OBJ material came from (by its image's file name)."""
    image = material.image
    filename = getattr(image, "filename", None) if image is not None else None
    if filename:
        for name in texture_files:
            if Path(filename).name == Path(name).name:
                return name
    return next(iter(texture_files)) if len(texture_files) == 1 else None


def merge_sources(sources: list[SourceAppearance]) -> SourceAppearance:
    """Several files' appearances as one (materials concatenated, indices offset)."""
    if len(sources) == 1:
        return sources[0]
    materials, face_material, uvs, colors, warnings = [], [], [], [], []
    any_uv = any(s.appearance.uv is not None for s in sources)
    any_color = any(s.appearance.colors is not None for s in sources)
    for source in sources:
        a, n = source.appearance, len(source.corners)
        face_material.append(a.face_material + len(materials))
        materials += a.materials
        uvs.append(a.uv if a.uv is not None else np.full((n, 3, 2), np.nan, np.float32))
        colors.append(a.colors if a.colors is not None else np.full((n, 3, 4), 255, np.uint8))
        warnings += a.warnings
    return SourceAppearance(np.concatenate([s.corners for s in sources]), Appearance(
        materials, np.concatenate(face_material), np.concatenate(uvs) if any_uv else None,
        np.concatenate(colors) if any_color else None, warnings))


def transfer(source: SourceAppearance, vertices: np.ndarray, faces: np.ndarray) -> Appearance:
    """Carry a source appearance onto a repaired mesh of the same surface (same coordinates).

    Parameters
    ----------
    vertices, faces
        (V, 3) float64 and (F, 3) int of the repaired mesh (source coordinates).

    Returns
    -------
    The appearance aligned with ``faces``: each face takes the material and the per-corner
    UVs/colours of the source face whose centroid is nearest, corner by nearest corner.
    """
    a = source.appearance
    target = np.asarray(vertices, float)[np.asarray(faces)]
    _, nearest = cKDTree(source.corners.mean(axis=1)).query(target.mean(axis=1))
    matched = source.corners[nearest]  # (F, 3, 3)
    distance = np.linalg.norm(target[:, :, None, :] - matched[:, None, :, :], axis=-1)
    corner = distance.argmin(axis=2)  # (F, 3): source corner of each target corner
    rows = nearest[:, None]
    uv = None if a.uv is None else a.uv[rows, corner]
    colors = None if a.colors is None else a.colors[rows, corner]
    return Appearance(a.materials, a.face_material[nearest], uv, colors, list(a.warnings))


def area_weighted_albedo(vertices: np.ndarray, faces: np.ndarray,
                         appearance: Appearance, samples: int = 200_000,
                         seed: int = 0) -> np.ndarray:
    """(3,) mean surface albedo in [0, 1], weighted by area (Monte Carlo over the surface).

    Texture lookups are nearest-texel with repeat wrap; vertex colours interpolate
    barycentrically. A reference for tests and reports.
    """
    rng = np.random.default_rng(seed)
    tri = np.asarray(vertices, float)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(faces), samples, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(samples)), rng.random(samples)
    bary = np.column_stack([1 - r1, r1 * (1 - r2), r1 * r2])
    colour = np.ones((samples, 3))
    for index, material in enumerate(appearance.materials):
        pick = appearance.face_material[face] == index
        colour[pick] *= material.color[:3]
        if material.texture is not None and appearance.uv is not None:
            uv = (appearance.uv[face[pick]] * bary[pick][:, :, None]).sum(axis=1)
            h, w = material.texture.shape[:2]
            col = np.floor(np.mod(uv[:, 0], 1.0) * w).astype(int).clip(0, w - 1)
            row = np.floor((1.0 - np.mod(uv[:, 1], 1.0)) * h).astype(int).clip(0, h - 1)
            colour[pick] *= material.texture[row, col, :3] / 255.0
    if appearance.colors is not None:
        corner = appearance.colors[face][:, :, :3] / 255.0
        colour *= (corner * bary[:, :, None]).sum(axis=1)
    return colour.mean(axis=0)

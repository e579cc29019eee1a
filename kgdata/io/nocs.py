"""NOCS-format frames: the output of ``kgdata render`` (CAMERA layout), read back the way the
NOCS / SPD / SGPA loaders read it.

Layout::

    <out>/<scene:05d>/
        <frame:04d>_color.png     8-bit 3-channel colour (cv2 BGR order on disk)
        <frame:04d>_depth.png     uint16 single channel, millimetres, OBJECT depth only: the
                                  rendered objects where they are visible, 0 elsewhere (as in
                                  the released CAMERA data)
        <frame:04d>_composed.png  uint16 single channel, millimetres: per pixel the nearer of
                                  object and background depth (CAMERA's later "composed"
                                  depth; what SPD/SGPA's ``load_composed_depth`` reads); 0 = none
        <frame:04d>_mask.png      8-bit single channel (``cv2.imread(p)[:, :, 2]`` gives it
                                  back): 255 = background, otherwise the instance id of
                                  column 1 of ``_meta.txt``; ids 1..N, N < 20
        <frame:04d>_coord.png     8-bit 3-channel NOCS map: R, G, B = (x + 0.5, y + 0.5,
                                  0.5 − z)·255 rounded, of the canonical coordinates (x, y, z)
                                  of the surface seen at the pixel (written through cv2, so the
                                  array passed to it is B, G, R); 0 where the mask is 255.
                                  Loaders: ``c = imread(p)[:, :, (2, 1, 0)] / 255; c[..., 2] =
                                  1 − c[..., 2]; nocs = c − 0.5``
        <frame:04d>_meta.txt      one line per instance, distractors included:
                                  ``inst_id cls_id synset_id model_id`` (CAMERA); distractors
                                  have cls_id 0; synset 00000000 when unknown
        <frame:04d>_label.json    per instance (keys below); written last: it marks the frame
                                  complete
        scene_camera.json         intrinsics of every frame of the scene (``fx fy cx cy width
                                  height K``), ``depth_unit_m`` 0.001, the background and its
                                  table plane
        contact_sheet.png         every frame with projected 3D boxes and axes (to look at)
        scene.json                kgdata's record of the scene (input hash for resume, frames
                                  skipped with reasons, timings); written last
        .frames.json              only while a scene is unfinished: the frames complete so far
                                  (:mod:`kgdata.render.scene`, frame-level resume)

``_label.json``: ``{"format": "kgdata-nocs-label/1", "frame": str, "instances": [...]}`` with,
per instance, ``inst_id``, ``class_id`` (0 = distractor), ``category``, ``synset``,
``model_id``, ``model_path`` (the normalised model folder, relative to the dataset root, so
that a dataset and its models move together; :func:`model_folder` resolves it), ``sRT``
(4x4: NOCS frame -> camera, metres), ``R`` (3x3), ``t`` (3, m), ``scale`` (s, the metric
bbox diagonal), ``size`` (3: NOCS-space bbox extents, diagonal 1, as SPD's ``sizes``),
``metric_size`` (3, m), ``bbox``
([y1, x1, y2, x2] of the mask, y2 and x2 exclusive, as SPD), ``visible_px``,
``handle_visible`` (mugs: whether handle pixels are visible; ``null`` otherwise).

Depth 0 means no depth; SPD treats 32001 as invalid, which kgdata never writes (depths beyond
32 m are written as 0).

This render layout is not the released CAMERA tree (``_composed.png`` beside the frames, any
number of frames per folder, models in the NOCS frame): ``kgdata export nocs``
(:mod:`kgdata.export.nocs`) writes that tree from it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from kgdata.errors import InputError
from kgdata.io.atomic import write_bytes, write_json
from kgdata.io.records import read_json, validated

LABEL_FORMAT = "kgdata-nocs-label/1"
BACKGROUND_ID = 255
_MAX_DEPTH_MM = 32000  # 32001 is SPD's invalid marker; farther is written as 0

#: ShapeNet synsets of the NOCS categories (CAMERA meta column 3).
SYNSETS = {"bottle": "02876657", "bowl": "02880940", "camera": "02942699", "can": "02946921",
           "laptop": "03642806", "mug": "03797390"}
UNKNOWN_SYNSET = "00000000"
#: The files of one frame (:func:`frame_path` suffixes), the completion marker ``label`` last.
FRAME_SUFFIXES = ("color", "depth", "composed", "mask", "coord", "meta", "label")
_SCENE_NAME = re.compile(r"^\d{5}$")
_FRAME_NAME = re.compile(r"^(\d{4})_meta\.txt$")
#: Files every frame has (``_composed.png`` and ``_label.json`` are optional in the format).
FRAME_FILES: tuple[str, ...] = ("color", "depth", "mask", "coord", "meta")
_FRAME_FILE = re.compile(r"^(\d{4})_(color|depth|composed|mask|coord|meta|label)\.(png|txt|json)$")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@dataclass
class NocsInstance:
    """One instance of a frame (a ``_label.json`` entry); see the module docstring."""

    inst_id: int
    class_id: int
    category: str
    synset: str
    model_id: str
    sRT: np.ndarray
    size: np.ndarray
    visible_px: int = 0
    bbox: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    handle_visible: bool | None = None
    model_path: str = ""

    @property
    def scale(self) -> float:
        """The NOCS scale s (metric bbox diagonal, m)."""
        return float(np.cbrt(np.linalg.det(self.sRT[:3, :3])))

    def to_json(self) -> dict[str, Any]:
        s = self.scale
        return {"inst_id": self.inst_id, "class_id": self.class_id, "category": self.category,
                "synset": self.synset, "model_id": self.model_id, "model_path": self.model_path,
                "sRT": self.sRT.tolist(), "R": (self.sRT[:3, :3] / s).tolist(),
                "t": self.sRT[:3, 3].tolist(), "scale": s, "size": self.size.tolist(),
                "metric_size": (self.size * s).tolist(), "bbox": list(self.bbox),
                "visible_px": self.visible_px, "handle_visible": self.handle_visible}


class LabelEntry(BaseModel):
    """One instance of a ``_label.json`` as read (the module docstring; ``R``, ``t``,
    ``scale`` and ``metric_size`` follow from ``sRT`` and ``size`` and are not read)."""

    inst_id: int
    class_id: int
    category: str
    synset: str
    model_id: str
    model_path: str = ""
    sRT: list[list[float]]
    size: list[float] = Field(min_length=3, max_length=3)
    visible_px: int
    bbox: list[int] = Field(min_length=4, max_length=4)
    handle_visible: bool | None = None

    @field_validator("sRT")
    @classmethod
    def _four_by_four(cls, value: list[list[float]]) -> list[list[float]]:
        if len(value) != 4 or any(len(row) != 4 for row in value):
            raise ValueError("a 4x4 matrix (rows of 4 numbers)")
        return value

    def instance(self) -> NocsInstance:
        return NocsInstance(self.inst_id, self.class_id, self.category, self.synset,
                            self.model_id, np.asarray(self.sRT, float),
                            np.asarray(self.size, float), self.visible_px, list(self.bbox),
                            self.handle_visible, self.model_path)


class LabelRecord(BaseModel):
    """A ``_label.json`` as read: ``format``, ``frame`` and the instances."""

    format: str | None = None
    frame: str | None = None
    instances: list[LabelEntry]


class ScenePlane(BaseModel):
    """The table plane of ``scene_camera.json``: ``normal . X + offset = 0`` (camera frame, m)."""

    model_config = ConfigDict(extra="allow")

    normal: list[float] = Field(min_length=3, max_length=3)
    offset: float


class SceneCamera(BaseModel):
    """``scene_camera.json`` as read (the module docstring); other keys are kept."""

    model_config = ConfigDict(extra="allow")

    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    K: list[list[float]] | None = None
    depth_unit_m: float = Field(0.001, gt=0)
    plane: ScenePlane | None = None


@dataclass
class NocsFrame:
    """One frame in memory.

    Attributes
    ----------
    color
        (H, W, 3) uint8 RGB.
    depth
        (H, W) uint16 mm, object depth only.
    composed
        (H, W) uint16 mm, objects over background.
    mask
        (H, W) uint8: 255 background, else instance id.
    coord
        (H, W, 3) float32 canonical coordinates in [-0.5, 0.5]; ignored where mask is 255.
    instances
        In meta.txt order.
    """

    color: np.ndarray
    depth: np.ndarray
    composed: np.ndarray | None
    mask: np.ndarray
    coord: np.ndarray
    instances: list[NocsInstance]


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """(H, W) float metres -> uint16 millimetres (rounded; 0 stays 0, beyond 32 m -> 0)."""
    mm = np.round(np.asarray(depth, np.float64) * 1000.0)
    return np.where((mm > 0) & (mm <= _MAX_DEPTH_MM), mm, 0).astype(np.uint16)


def encode_coord(coord: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The ``_coord.png`` array as cv2 writes it: (H, W, 3) uint8 B, G, R.

    coord: (H, W, 3) canonical coordinates; mask: (H, W) uint8 (255 = background -> 0).
    """
    bgr = np.zeros(coord.shape, np.uint8)
    foreground = mask != BACKGROUND_ID
    if not foreground.any():
        return bgr
    y0, x0, y1, x1 = mask_bbox(foreground)  # the masked gathers cost by the pixels they scan
    foreground, xyz = foreground[y0:y1, x0:x1], coord[y0:y1, x0:x1][foreground[y0:y1, x0:x1]]
    values = np.column_stack([0.5 - xyz[:, 2], xyz[:, 1] + 0.5, xyz[:, 0] + 0.5])  # B, G, R
    bgr[y0:y1, x0:x1][foreground] = np.clip(np.round(values * 255.0), 0, 255).astype(np.uint8)
    return bgr


def mask_bbox(where: np.ndarray) -> list[int]:
    """[y1, x1, y2, x2] of a non-empty (H, W) bool mask, y2 and x2 exclusive (SPD's convention)."""
    rows, cols = np.flatnonzero(where.any(axis=1)), np.flatnonzero(where.any(axis=0))
    return [int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1]


def decode_coord(image_bgr: np.ndarray) -> np.ndarray:
    """Canonical coordinates (H, W, 3) float32 from a ``cv2.imread`` of ``_coord.png``."""
    c = image_bgr[:, :, (2, 1, 0)].astype(np.float32) / 255.0
    c[:, :, 2] = 1.0 - c[:, :, 2]
    return c - 0.5


def format_meta(instances: list[NocsInstance]) -> str:
    """``_meta.txt`` text: ``inst_id cls_id synset_id model_id`` per line."""
    return "".join(f"{i.inst_id} {i.class_id} {i.synset} {i.model_id}\n" for i in instances)


def encode_png(image: np.ndarray, path: str | Path = "image", photo: bool = False) -> bytes:
    """PNG bytes of an array as cv2 would write it (cv2's default, fast compression); with
    ``photo``, of a B, G, R (H, W, 3) uint8 image as :func:`kgdata.io.png.encode_photo` writes
    it (the Sub filter and Huffman-only deflate: a photograph's noise leaves string matching
    next to nothing to find)."""
    if image.size == 0:
        raise InputError(path, f"an empty image {image.shape} cannot be written as a PNG")
    if photo:
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise InputError(path, f"photo PNGs are (H, W, 3) uint8, not {image.shape} "
                                   f"{image.dtype}")
        from kgdata.io.png import encode_photo  # here: it imports numba, ~0.4 s per command

        return encode_photo(image)
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise InputError(path, "PNG encoding failed")
    return data.tobytes()


def encode_frame(frame: NocsFrame, coord_bgr: np.ndarray | None = None) -> dict[str, bytes]:
    """Every file of a frame except the label: suffix -> bytes (``coord_bgr``: the frame's
    :func:`encode_coord`, when the caller has it already)."""
    if coord_bgr is None:
        coord_bgr = encode_coord(frame.coord, frame.mask)
    return {
        "color": encode_png(cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR), photo=True),
        "depth": encode_png(frame.depth),
        "composed": encode_png(frame.composed),
        "mask": encode_png(frame.mask),
        "coord": encode_png(coord_bgr),
        "meta": format_meta(frame.instances).encode("utf-8"),
    }


def frame_path(scene_dir: Path, frame: int, suffix: str) -> Path:
    """``<scene_dir>/<frame:04d>_<suffix>.png`` (``.txt`` for meta, ``.json`` for label)."""
    ext = {"meta": "txt", "label": "json"}.get(suffix, "png")
    return Path(scene_dir) / f"{frame:04d}_{suffix}.{ext}"


def write_frame(scene_dir: Path, frame: int, data: NocsFrame,
                encoded: dict[str, bytes] | None = None) -> None:
    """Write one frame atomically; the ``_label.json`` goes last as the completion marker."""
    encoded = encode_frame(data) if encoded is None else encoded
    frame_path(scene_dir, frame, "label").unlink(missing_ok=True)
    for suffix, payload in encoded.items():
        write_bytes(frame_path(scene_dir, frame, suffix), payload)
    write_json(frame_path(scene_dir, frame, "label"),
               {"format": LABEL_FORMAT, "frame": f"{Path(scene_dir).name}/{frame:04d}",
                "instances": [i.to_json() for i in data.instances]})


def write_scene_camera(scene_dir: Path, camera: dict[str, Any]) -> None:
    """``scene_camera.json``: intrinsics (``fx fy cx cy width height K``) and background."""
    write_json(Path(scene_dir) / "scene_camera.json", {"depth_unit_m": 0.001, **camera})


# --- reading, with the loaders' semantics -------------------------------------------------

def model_folder(root: Path, instance: NocsInstance, models: Path | None = None) -> Path:
    """The normalised model folder of ``instance`` in the dataset at ``root`` (a scenes folder).

    ``models`` given (a normalize output folder): ``<models>/<category>/<instance>``, the last
    two parts of the label's ``model_path``. Otherwise the label's path, relative to ``root``;
    when that holds no model (the run was moved or copied away from the models the path led
    to), the run's own normalize output beside the scenes, ``<root>/../models/<category>/
    <instance>``, when that holds one. The folder returned may not exist: callers check it.
    """
    relative = Path(instance.model_path)
    if models is not None:
        return Path(models) / relative.parent.name / relative.name
    folder = Path(root) / relative
    beside = Path(root).parent / "models" / relative.parent.name / relative.name
    if not (folder / "meta.json").is_file() and (beside / "meta.json").is_file():
        return beside
    return folder


def scene_dirs(root: Path) -> list[Path]:
    """Scene folders (five digits) under ``root``, sorted."""
    return sorted(p for p in Path(root).iterdir() if p.is_dir() and _SCENE_NAME.match(p.name))


def frame_indices(scene_dir: Path) -> list[int]:
    """Frames of a scene folder (those with a ``_meta.txt``), sorted."""
    return sorted(int(m.group(1)) for p in Path(scene_dir).iterdir()
                  if (m := _FRAME_NAME.match(p.name)))


def frame_stems(scene_dir: Path) -> list[int]:
    """Every frame of a scene folder: any ``<frame:04d>_<kind>.<ext>`` file makes one."""
    return sorted({int(m.group(1)) for p in Path(scene_dir).iterdir()
                   if (m := _FRAME_FILE.match(p.name))})


def scene_has_labels(scene_dir: Path) -> bool:
    """Whether any frame of the folder has a ``_label.json`` (a kgdata scene)."""
    return any(Path(scene_dir).glob("[0-9][0-9][0-9][0-9]_label.json"))


def missing_files(scene_dir: Path, frame: int, labelled: bool) -> list[str]:
    """File names of ``frame`` that are missing (its label too when ``labelled``)."""
    kinds = FRAME_FILES + (("label",) if labelled else ())
    return [frame_path(scene_dir, frame, k).name for k in kinds
            if not frame_path(scene_dir, frame, k).is_file()]


def not_png(path: Path) -> bool:
    """Whether an existing ``.png`` file lacks the PNG signature (a JPEG or junk so named)."""
    try:
        with open(path, "rb") as handle:
            return handle.read(8) != _PNG_MAGIC
    except OSError:
        return True


def _imread(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise InputError(path, "missing")
    image = cv2.imread(str(path), flags)
    if image is None:
        raise InputError(path, "cannot be decoded as an image")
    return image


def read_color(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB."""
    image = _imread(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth(path: Path) -> np.ndarray:
    """(H, W) uint16 mm; also decodes the 3-channel ``G·256 + R`` encoding (BGR indexing)."""
    image = _imread(path, cv2.IMREAD_UNCHANGED)
    if image.ndim == 3:
        image = image[:, :, 1].astype(np.uint16) * 256 + image[:, :, 2].astype(np.uint16)
    if image.dtype != np.uint16:
        raise InputError(path, f"depth must be uint16 millimetres, got {image.dtype}")
    return image


def read_mask(path: Path) -> np.ndarray:
    """(H, W) uint8 instance ids (255 background): channel 2 of ``cv2.imread``."""
    return _imread(path, cv2.IMREAD_COLOR)[:, :, 2]


def read_coord(path: Path) -> np.ndarray:
    """(H, W, 3) float32 canonical coordinates (see :func:`decode_coord`)."""
    image = _imread(path, cv2.IMREAD_COLOR)
    return decode_coord(image)


def read_meta(path: Path) -> list[tuple[int, int, str, str]]:
    """``(inst_id, cls_id, synset_or_name, model_id)`` per line (REAL: model_id = '')."""
    if not path.is_file():
        raise InputError(path, "missing")
    rows = []
    for number, line in enumerate(path.read_text("utf-8").splitlines(), 1):
        parts = line.strip().split(" ")
        if not line.strip():
            continue
        if len(parts) not in (3, 4):
            raise InputError(path, f"line {number}: expected 3 (REAL) or 4 (CAMERA) fields")
        try:
            rows.append((int(parts[0]), int(parts[1]), parts[2],
                         parts[3] if len(parts) == 4 else ""))
        except ValueError:
            raise InputError(path, f"line {number}: inst_id and cls_id must be integers") from None
    return rows


def read_label(path: Path) -> list[NocsInstance]:
    """The instances of a ``_label.json``, read through :class:`LabelRecord`.

    Raises
    ------
    InputError
        Missing, not JSON, or a field that does not match (named, e.g. ``instances.0.sRT``).
    """
    record = validated(path, LabelRecord, read_json(path))
    return [entry.instance() for entry in record.instances]


def read_scene_camera(scene_dir: Path) -> dict[str, Any]:
    """The parsed ``scene_camera.json``, checked against :class:`SceneCamera` (an error names
    the file and the field); the keys as written.
    """
    path = Path(scene_dir) / "scene_camera.json"
    data = read_json(path)
    validated(path, SceneCamera, data)
    return data


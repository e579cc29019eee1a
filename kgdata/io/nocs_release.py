"""The released NOCS data (CAMERA25 and REAL275) as downloaded, read for ``kgdata ingest nocs``.

Layout of a data root (NOCS's; any part may be absent)::

    CAMERA/{train,val}/<scene:05d>/<frame:04d>_{color,depth,mask,coord}.png, _meta.txt
        colour: 8-bit RGB (cv2 BGR on disk). depth: RGBA uint8, millimetres encoded
        ``G·256 + R`` (cv2's BGR indexing: ``img[:, :, 1] * 256 + img[:, :, 2]``), 32000 and
        32001 = no depth (the empty background). mask: RGBA uint8, instance ids in R, 255 =
        background, the other channels ignored. coord: RGBA uint8 NOCS map, R, G, B = (x + 0.5,
        y + 0.5, 0.5 − z)·255 as in :mod:`kgdata.io.nocs`, alpha ignored, white on the
        background. meta: ``inst_id cls_id synset_id model_id`` per line, class 0 = distractor.
    Real/{train,test}/scene_<n>/<frame:04d>_{color,depth,mask,coord}.png, _meta.txt
        depth: uint16 single channel, millimetres (0 = none; the whole scene). mask: 8-bit L.
        coord: 8-bit RGB. meta: ``inst_id cls_id model_name`` per line.
    camera_full_depths/{train,val}/<scene:05d>/<frame:04d>_composed.png
        CAMERA's composed depth (objects over the real background), uint16 mm.
    gts/val/results_val_<scene:05d>_<frame:04d>.pkl,
    gts/real_test/results_real_test_scene_<n>_<frame:04d>.pkl
        NOCS's ground truth, pickles of a dict: ``gt_RTs`` (n, 4, 4) sRT NOCS -> camera (m),
        and where present ``gt_class_ids`` (n,), ``gt_scales`` (n, 3) NOCS box extents
        (diagonal 1), ``gt_bboxes`` (n, 4), ``handle_visibility`` or ``gt_handle_visibility``
        (n,), ``obj_list``, ``image_path``. Read only by :func:`read_ground_truth`, which refuses
        any pickle that names anything but numpy's array reconstruction (a pickle can run code).
    obj_models/{train,val}/<synset>/<model_id>/model.obj
        CAMERA's ShapeNet models: z mirrored relative to the NOCS map (a vertex ``(x, y, z)``
        of the NOCS frame is ``(x, y, −z)`` here), unit bbox diagonal.
    obj_models/{real_train,real_test}/<model_name>.obj, <model_name>.txt
        REAL275's scanned models in metres, in the NOCS frame's axes; the ``.txt`` holds the
        metric bbox extents (3 numbers), whose norm is the NOCS scale.

Intrinsics (not in the files): CAMERA fx = fy = 577.5, cx = 319.5, cy = 239.5; REAL
fx = 591.0125, fy = 590.16775, cx = 322.525, cy = 244.11084 (640x480).
"""

from __future__ import annotations

import io
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kgdata.categories import SPD_ORDER
from kgdata.errors import InputError
from kgdata.io.models import read_obj
from kgdata.io.nocs import SYNSETS, UNKNOWN_SYNSET, read_depth, read_meta

#: Encoded CAMERA depths that mean "no depth".
NO_DEPTH_MM = (32000, 32001)
#: Class ids a meta line may carry (0 distractor, 1..6 the NOCS categories).
CLASS_IDS = range(0, len(SPD_ORDER) + 1)


@dataclass(frozen=True)
class ReleaseSplit:
    """Where one released split lies under a data root, and what it is.

    Attributes
    ----------
    name
        ``camera/train``, ``camera/val``, ``real/train`` or ``real/test``.
    frames
        The frames' folder (``CAMERA/train`` ...), relative to the root.
    scene_pattern
        Scene folder names it holds; group 1 is the scene number.
    composed
        The composed depths' folder (CAMERA), or ``None``.
    ground_truth
        ``gts`` file name pattern with ``{scene}`` and ``{frame}``, or ``None``.
    models
        The ``obj_models`` folder of its models.
    real
        REAL275 (scanned models, uint16 depth) rather than CAMERA25.
    """

    name: str
    frames: str
    scene_pattern: str
    composed: str | None
    ground_truth: str | None
    models: str
    real: bool


SPLITS: dict[str, ReleaseSplit] = {s.name: s for s in (
    ReleaseSplit("camera/train", "CAMERA/train", r"^(\d{5})$", "camera_full_depths/train", None,
                 "obj_models/train", False),
    ReleaseSplit("camera/val", "CAMERA/val", r"^(\d{5})$", "camera_full_depths/val",
                 "gts/val/results_val_{scene}_{frame}.pkl", "obj_models/val", False),
    ReleaseSplit("real/train", "Real/train", r"^scene_(\d+)$", None, None,
                 "obj_models/real_train", True),
    ReleaseSplit("real/test", "Real/test", r"^scene_(\d+)$", None,
                 "gts/real_test/results_real_test_{scene}_{frame}.pkl", "obj_models/real_test",
                 True),
)}

_FRAME_META = re.compile(r"^(\d{4})_meta\.txt$")


def release_scenes(root: Path, split: ReleaseSplit) -> list[tuple[int, Path]]:
    """``(scene number, folder)`` of a split's scene folders, by number."""
    folder = Path(root) / split.frames
    pattern = re.compile(split.scene_pattern)
    found = [(int(m.group(1)), p) for p in folder.iterdir()
             if p.is_dir() and (m := pattern.match(p.name))]
    return sorted(found)


def release_frames(scene_dir: Path) -> list[int]:
    """Frame numbers of a released scene folder: every ``<frame:04d>_meta.txt``, sorted."""
    return sorted(int(m.group(1)) for p in Path(scene_dir).iterdir()
                  if (m := _FRAME_META.match(p.name)))


def release_depth(path: Path) -> np.ndarray:
    """(H, W) uint16 mm of a released depth PNG: uint16 as is, the RGBA ``G·256 + R``
    encoding decoded with 32000 and 32001 as 0 (no depth)."""
    depth = read_depth(path)
    return np.where(np.isin(depth, NO_DEPTH_MM), 0, depth).astype(np.uint16)


@dataclass(frozen=True)
class MetaRow:
    """One line of a released ``_meta.txt``, in kgdata's terms.

    ``synset`` is the ShapeNet synset (REAL: the category's, from the class id; distractors
    00000000), ``model_id`` the ShapeNet id (CAMERA) or the scanned model's name (REAL).
    """

    inst_id: int
    class_id: int
    synset: str
    model_id: str


def release_meta(path: Path, real: bool) -> list[MetaRow]:
    """The lines of a released ``_meta.txt`` (CAMERA 4 fields, REAL 3).

    Raises
    ------
    InputError
        Missing, a line of the wrong shape, or a class id outside 0..6.
    """
    rows = []
    for number, (inst_id, class_id, third, fourth) in enumerate(read_meta(path), 1):
        if class_id not in CLASS_IDS:
            raise InputError(path, f"line {number}: class id {class_id} is outside 0-6")
        if real != (fourth == ""):
            raise InputError(path, f"line {number}: expected {'3' if real else '4'} fields "
                             f"({'REAL' if real else 'CAMERA'} meta)")
        if real:
            synset = SYNSETS[SPD_ORDER[class_id - 1]] if class_id else UNKNOWN_SYNSET
            rows.append(MetaRow(inst_id, class_id, synset, third))
        else:
            rows.append(MetaRow(inst_id, class_id, third, fourth))
    return rows


# --- ground-truth pickles -------------------------------------------------------------------

#: The only globals a ground-truth pickle may name: numpy's array and scalar reconstruction.
_ALLOWED_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
}


class ArraysOnlyUnpickler(pickle.Unpickler):
    """An unpickler that builds plain containers, numbers, strings and numpy arrays, and refuses
    every other global (functions, classes: what makes a pickle run code) before calling it."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _ALLOWED_GLOBALS:
            raise pickle.UnpicklingError(f"refused global {module}.{name}")
        return super().find_class(module, name)


def read_ground_truth(path: Path) -> dict[str, np.ndarray]:
    """NOCS's ground truth of one frame (layout in the module docstring), through
    :class:`ArraysOnlyUnpickler`.

    Returns
    -------
    ``gt_RTs`` (n, 4, 4) float64, and those of ``gt_class_ids`` (n,) int64, ``gt_scales``
    (n, 3) float64, ``handle_visibility`` (n,) bool (from either name) that the file has.

    Raises
    ------
    InputError
        Unreadable, a refused global, or arrays of the wrong shape.
    """
    try:
        data = ArraysOnlyUnpickler(io.BytesIO(Path(path).read_bytes())).load()
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError,
            AttributeError, IndexError) as exc:
        raise InputError(path, f"not a ground-truth pickle kgdata reads ({exc})") from None
    if not isinstance(data, dict) or "gt_RTs" not in data:
        raise InputError(path, "no gt_RTs in the pickle")
    poses = np.asarray(data["gt_RTs"], np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
        raise InputError(path, f"gt_RTs must be finite (n, 4, 4), got {poses.shape}")
    found = {"gt_RTs": poses}
    count = len(poses)
    optional = {"gt_class_ids": ("gt_class_ids", np.int64, (count,)),
                "gt_scales": ("gt_scales", np.float64, (count, 3)),
                "handle_visibility": ("handle_visibility", bool, (count,)),
                "gt_handle_visibility": ("handle_visibility", bool, (count,))}
    for key, (name, dtype, shape) in optional.items():
        if key in data:
            value = np.asarray(data[key]).astype(dtype)
            if value.shape != shape:
                raise InputError(path, f"{key} must have shape {shape}, got {value.shape}")
            found[name] = value
    return found


# --- models ---------------------------------------------------------------------------------

def release_model_files(root: Path, split: ReleaseSplit, synset: str, model_id: str,
                        ) -> list[Path]:
    """The files of one released model (``model.obj``; REAL: the ``.obj`` and its ``.txt``),
    or ``[]`` when they are not all there."""
    folder = Path(root) / split.models
    files = ([folder / f"{model_id}.obj", folder / f"{model_id}.txt"] if split.real
             else [folder / synset / model_id / "model.obj"])
    return files if all(p.is_file() for p in files) else []


def read_release_model(files: list[Path], real: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """A released model in kgdata's NOCS frame.

    CAMERA: the z mirror undone (``z -> −z``, faces reversed so normals stay outward). REAL:
    divided by the norm of the ``.txt`` extents.

    Returns
    -------
    vertices (V, 3) float64 NOCS, faces (F, 3) int64, and the metric diagonal in metres
    (REAL; CAMERA models carry no units: 0.0).
    """
    vertices, faces, _ = read_obj(files[0])
    if real:
        try:
            extents = np.loadtxt(files[1], dtype=np.float64).reshape(-1)
        except ValueError as exc:
            raise InputError(files[1], f"not a list of numbers ({exc})") from None
        diagonal = float(np.linalg.norm(extents))
        if extents.shape != (3,) or not diagonal > 0:
            raise InputError(files[1], f"expected 3 positive extents, got {extents.tolist()}")
        return vertices / diagonal, faces, diagonal
    return vertices * np.array([1.0, 1.0, -1.0]), faces[:, ::-1].copy(), 0.0

"""Grasp labels and graspness: the outputs of ``kgdata grasp objects`` and ``grasp scenes``.

Object labels, one file per instance, GraspNet-1Billion's ``<obj>_labels.npz`` layout (its four
arrays, read by graspnetAPI's loaders unchanged) plus the grid and gripper that define them::

    <out>/<category>/<instance>.npz
        points     (Np, 3) float32   grasp points, metric object frame (NOCS axes, metres:
                                     NOCS coordinates times the instance's metric diagonal)
        offsets    (Np, V, A, D, 3) float32  [in-plane angle (rad), depth (m), width (m)]
        collision  (Np, V, A, D) bool  no force closure, or the gripper hits the object itself,
                                       or holds fewer than ``empty_points`` of it between the
                                       fingers (an empty grasp)
        scores     (Np, V, A, D) float32  smallest friction coefficient mu in ``friction_levels``
                                          for which the two contacts of that candidate (at its
                                          depth) are in force closure; -1 when none
        views            (V, 3) float64  approach views: candidate v approaches along -views[v]
                                         (GraspNet's ``generate_views``, Fibonacci sphere)
        angles           (A,) float64    in-plane angles (rad), k*pi/A
        depths           (D,) float64    depths (m): the fingertips pass this beyond the point
        friction_levels  (L,) float64    the mu grid (GraspNet: 0.1 ... 1.0)
        gripper          () str          the gripper config as JSON (:mod:`kgdata.grasp.gripper`)
        format           () str          ``"kgdata-grasp-label/2"``
    <out>/<category>/<instance>.json   provenance: ``format``, ``model`` (folder),
        ``category``, ``instance`` and ``model_input_hash`` (the model's ``meta.json``
        ``input_hash``: readers refuse a label of another model), ``metric_diagonal``,
        ``gripper`` (the full config), ``grid`` (``views``, ``angles``, ``depths``,
        ``friction_levels``), ``counts`` (``points``, ``candidates``,
        ``collision_free``, ``per_mu`` {level: collision-free candidates}), ``warnings``,
        ``input_hash`` (an unchanged instance is skipped on rerun); written last, so its
        presence marks a complete label
    <out>/<category>/<instance>.png    the best collision-free grasps drawn on the object
    <out>/summary.json                 the run report and the counts per mu level

Candidate (i, v, k, j) decodes as GraspNet documents it: rotation
``batch_viewpoint_params_to_matrix(-views[v], offsets[..., 0])``
(:func:`kgdata.grasp.candidates.grasp_rotations`; columns x approach, y closing, z height),
translation ``points[i]`` (the grasp point), depth ``offsets[..., 1]`` and width
``offsets[..., 2]``: the fingertips' centre is ``points[i] + depth * x``, the fingers at
``+- width / 2`` along y from it. The jaws close on that line (dex-net's line of action), so
``scores`` carries a separate mu per depth. GraspNet's API score is ``1.1 - mu``; its training
loaders keep ``0 < mu <= 0.4`` and not ``collision``.
The npz is deterministic (fixed zip timestamps) and written by streaming blocks of points
(:mod:`kgdata.io.npz`), so labels larger than memory can be written; :func:`iter_label_blocks`
reads them back the same way. Scene collision grids are written from their runs
(:class:`~kgdata.io.npz.SparseBool`); ``numpy.load`` reads both alike.

Scene labels, per frame of a NOCS scene folder::

    <out>/<scene:05d>/<frame:04d>_collision.npz
        inst_ids   (K,) int32    instance ids (``_label.json``) of the labelled instances
        arr_<k>    (Np_k, V, A, D) bool  instance k's candidates colliding with the other
                                         objects or the table, or with the object itself
                                         (GraspNet's ``collision_labels`` per object); with
                                         ``collision_scope = "observed"`` also those of label
                                         points no observed point takes its value from
                                         (not tested)
    <out>/<scene:05d>/<frame:04d>_graspness.npz
        label_points     (L, 3) float32  label points of every instance, camera frame (m)
        label_graspness  (L,) float32    s_i in [0, 1] (seed paper eq. 6); NaN at label
                                         points not tested (``collision_scope = "observed"``)
        label_instance   (L,) int32      instance id of each label point
        pixels           (M, 2) int32    (row, col) of the observed points
        points           (M, 3) float32  observed points, depth back-projected, camera frame
        graspness        (M,) float32    raw s of the nearest label point of the same instance
        graspness_normalized (M,) float32  graspness min-max normalised over the frame's
                                           observed points (GSNet's per-scene targets)
        graspable        (M,) bool       graspness_normalized > graspable_threshold
        instance         (M,) int32      instance id of each observed point
        distance         (M,) float32    distance (m) to that nearest label point
        graspness_map    (H, W) float32  raw s per pixel; NaN where there is no observed point
        graspness_normalized_map (H, W) float32  the normalised value per pixel (NaN: none)
        graspable_map    (H, W) bool     graspable per pixel
        graspable_threshold () float32   the threshold used
        mu_max           () float32      the threshold used
    <out>/<scene:05d>/<frame:04d>_graspness.png   heat map over the colour image
    <out>/cache/<category>/<instance>.npz         per-model candidate table and distance
                                                  field (:mod:`kgdata.grasp.model_cache`)
    <out>/report.json                             the run report
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from kgdata.errors import InputError
from kgdata.io.atomic import atomic_path
from kgdata.io.npz import Streamed, write_npz
from kgdata.io.records import read_json, validated

LABEL_FORMAT = "kgdata-grasp-label/2"
LABEL_ARRAYS = ("offsets", "collision", "scores")
GRID_ARRAYS = ("views", "angles", "depths", "friction_levels")
_DTYPES = {"points": np.float32, "offsets": np.float32, "collision": np.bool_,
           "scores": np.float32}


class LabelCounts(BaseModel):
    """``counts`` of an object label record."""

    points: int = Field(ge=0)
    candidates: int = Field(ge=0)
    collision_free: int = Field(ge=0)
    per_mu: dict[str, int]


class ObjectLabelRecord(BaseModel):
    """``<instance>.json`` of an object label, as read (the module docstring)."""

    model_config = ConfigDict(extra="allow")

    format: str
    model: str
    metric_diagonal: float = Field(gt=0)
    gripper: dict
    grid: dict
    counts: LabelCounts
    warnings: list[str]
    input_hash: str
    category: str | None = None
    instance: str | None = None
    model_input_hash: str | None = None


def label_identity_problem(label: Path, record: Mapping, key: str, model_dir: Path,
                           model_hash: str | None) -> str | None:
    """Why the label ``label`` (its ``record``) is not the label of the model ``key``
    (``<category>/<instance>``) in ``model_dir`` whose ``meta.json`` has ``model_hash``, or
    ``None`` when it is: the record names another category or instance (a label file swapped
    or copied into another's place), or another model input hash (a label of an older or
    other model under the same name). Records without these fields are not checked on them.
    """
    category, instance = key.split("/", 1)
    named = (record.get("category"), record.get("instance"))
    if named[0] is not None and named != (category, instance):
        return (f"{label}: the label of {named[0]}/{named[1]}, not of {key} "
                f"({model_dir}): a label file copied or swapped into another's place")
    recorded = record.get("model_input_hash")
    if recorded is not None and model_hash is not None and recorded != model_hash:
        return (f"{label}: labelled from another model than {model_dir / 'meta.json'} (model "
                f"input hash {recorded[:12]} against {model_hash[:12]}): label the model "
                "again with kgdata grasp objects")
    return None


def is_graspnet_label_folder(folder: Path) -> bool:
    """Whether ``folder`` looks like a GraspNet layout's ``grasp_label/`` (``<obj>_labels.npz``
    files and no kgdata ``<category>/<instance>.json`` records)."""
    folder = Path(folder)
    return (folder.is_dir() and any(folder.glob("*_labels.npz"))
            and not any(folder.glob("*/*.json")))


def read_label_record(path: Path) -> dict | None:
    """The ``<instance>.json`` record beside the label ``path`` (any suffix), checked against
    :class:`ObjectLabelRecord`; the keys as written. ``None`` when it is missing or cut short
    (not JSON): the label is then not complete.

    Raises
    ------
    InputError
        A complete record with a field that does not match (named).
    """
    record = Path(path).with_suffix(".json")
    try:
        data = read_json(record)
    except InputError:
        return None
    validated(record, ObjectLabelRecord, data)
    return data


@dataclass
class LabelGrid:
    """What a label file's candidate indices mean (see the module docstring)."""

    views: np.ndarray
    angles: np.ndarray
    depths: np.ndarray
    friction_levels: np.ndarray
    gripper: dict

    def arrays(self) -> dict[str, np.ndarray]:
        """The grid as the label file's arrays."""
        return {"views": np.asarray(self.views, np.float64),
                "angles": np.asarray(self.angles, np.float64),
                "depths": np.asarray(self.depths, np.float64),
                "friction_levels": np.asarray(self.friction_levels, np.float64),
                "gripper": np.asarray(json.dumps(self.gripper, sort_keys=True)),
                "format": np.asarray(LABEL_FORMAT)}


@dataclass
class GraspLabels:
    """One instance's labels (see the module docstring for shapes); ``grid`` is read with the
    whole file, ``None`` for the blocks of :func:`iter_label_blocks`."""

    points: np.ndarray
    offsets: np.ndarray
    collision: np.ndarray
    scores: np.ndarray
    grid: LabelGrid | None = None


def _part_array(part: Mapping[str, np.ndarray] | Path, name: str) -> np.ndarray:
    if isinstance(part, Mapping):
        return part[name]
    with np.load(part, allow_pickle=False) as data:
        return data[name]


def _part_blocks(parts: Sequence[Mapping[str, np.ndarray] | Path],
                 name: str) -> Iterator[np.ndarray]:
    for part in parts:
        yield _part_array(part, name)


def write_grasp_labels(path: Path, points: np.ndarray,
                       parts: Sequence[Mapping[str, np.ndarray] | Path], grid: LabelGrid) -> None:
    """Write an instance's labels from consecutive blocks of points.

    Parameters
    ----------
    points
        (Np, 3) grasp points.
    parts
        In point order, mappings or ``.npz`` files (:func:`write_label_part`) with ``offsets``,
        ``collision`` and ``scores`` of consecutive points; only one block is in memory at a time.
    grid
        The views, angles, depths, mu levels and gripper of the labels.
    """
    points = np.asarray(points, np.float32)
    shape = (len(grid.views), len(grid.angles), len(grid.depths))
    arrays = [Streamed("points", np.float32, points.shape, iter([points]))]
    for name in LABEL_ARRAYS:
        full = (len(points), *shape, *((3,) if name == "offsets" else ()))
        arrays.append(Streamed(name, _DTYPES[name], full, _part_blocks(parts, name)))
    for name, value in grid.arrays().items():
        arrays.append(Streamed(name, value.dtype, value.shape, iter([value])))
    write_npz(path, arrays)


def write_label_part(path: Path, offsets: np.ndarray, collision: np.ndarray,
                     scores: np.ndarray) -> None:
    """One block of labels (an intermediate file of the object stage), uncompressed."""
    buffer = io.BytesIO()
    np.savez(buffer, offsets=offsets.astype(np.float32), collision=collision.astype(bool),
             scores=scores.astype(np.float32))
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())


def _read_grid(path: Path, data) -> LabelGrid:
    """The grid arrays of an opened label npz; an older layout is an error naming the key."""
    for name in ("format", *GRID_ARRAYS, "gripper"):
        if name not in data.files:
            raise InputError(path, f"{name}: missing: a label file from an older layout (before "
                             f"{LABEL_FORMAT}); label the objects again with kgdata grasp objects")
    if str(data["format"]) != LABEL_FORMAT:
        raise InputError(path, f"format: {str(data['format'])!r}, expected {LABEL_FORMAT!r}")
    try:
        gripper = json.loads(str(data["gripper"]))
    except json.JSONDecodeError as exc:
        raise InputError(path, f"gripper: not JSON ({exc})") from None
    grid = LabelGrid(*(np.asarray(data[name], np.float64) for name in GRID_ARRAYS), gripper)
    if grid.views.ndim != 2 or grid.views.shape[1] != 3:
        raise InputError(path, f"views: expected (V, 3), got {grid.views.shape}")
    return grid


def read_label_grid(path: Path) -> LabelGrid:
    """The grid of a label file (the small arrays only)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            return _read_grid(path, data)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a grasp label file ({exc})") from None


def _check(path: Path, arrays: dict[str, np.ndarray], grid: LabelGrid | None = None) -> None:
    points, scores = arrays["points"], arrays["scores"]
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(path, f"points: expected (Np, 3), got {points.shape}")
    if scores.ndim != 4 or len(scores) != len(points):
        raise InputError(path, f"scores: expected (Np, V, A, D) with Np = {len(points)}, got "
                         f"{scores.shape}")
    if arrays["collision"].shape != scores.shape or arrays["offsets"].shape != (*scores.shape, 3):
        raise InputError(path, "offsets/collision do not match the shape of scores")
    if grid is not None and scores.shape[1:] != (len(grid.views), len(grid.angles),
                                                 len(grid.depths)):
        raise InputError(path, f"scores: shape {scores.shape} does not match the grid's views, "
                         "angles and depths")
    for name, dtype in _DTYPES.items():
        if name in arrays and np.dtype(arrays[name].dtype) != np.dtype(dtype):
            raise InputError(path, f"{name}: stored as {np.dtype(arrays[name].dtype)}, the "
                             f"format's is {np.dtype(dtype)}")


def _check_scores(path: Path, scores: np.ndarray, friction_levels: np.ndarray) -> None:
    """Scores are mu on the file's friction grid, or -1 (no force closure at any level)."""
    allowed = np.append(np.asarray(friction_levels, np.float32), np.float32(-1.0))
    off = ~np.isin(scores, allowed)
    if off.any():
        raise InputError(path, f"scores: {int(off.sum())} values are neither -1 nor a friction "
                         f"level of the file ({np.unique(scores[off])[:4].tolist()} ...): "
                         "not mu labels")


def read_grasp_labels(path: Path) -> GraspLabels:
    """Read a whole label file (GraspNet layout; see the module docstring)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            grid = _read_grid(path, data)
            arrays = {name: data[name] for name in ("points", *LABEL_ARRAYS)}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a grasp label file ({exc})") from None
    _check(path, arrays, grid)
    _check_scores(path, arrays["scores"], grid.friction_levels)
    return GraspLabels(**arrays, grid=grid)


def _open_member(zf: zipfile.ZipFile, name: str, path: Path):
    try:
        fp = zf.open(f"{name}.npy")
    except KeyError:
        raise InputError(path, f"no array {name!r}") from None
    try:
        version = np.lib.format.read_magic(fp)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, fortran, dtype = read_header(fp)
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        fp.close()
        raise InputError(path, f"{name}: not a .npy array ({exc})") from None
    if fortran:
        fp.close()
        raise InputError(path, f"{name}: Fortran-ordered arrays are not supported")
    return fp, shape, dtype


def _read_member(zf: zipfile.ZipFile, name: str, path: Path) -> np.ndarray:
    """A small member array read whole."""
    try:
        with zf.open(f"{name}.npy") as fp:
            return np.lib.format.read_array(fp, allow_pickle=False)
    except (KeyError, ValueError, OSError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"{name}: not a .npy array ({exc})") from None


def _require_format(zf: zipfile.ZipFile, path: Path) -> None:
    """An older layout (no grid, no ``format``) is an error naming the key."""
    if "format.npy" not in zf.namelist():
        raise InputError(path, f"format: missing: a label file from an older layout (before "
                         f"{LABEL_FORMAT}); label the objects again with kgdata grasp objects")


def label_grid(path: Path) -> tuple[int, int, int, int]:
    """``(Np, V, A, D)`` of a label file, from its ``scores`` header (nothing else is read)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            _require_format(zf, path)
            fp, shape, _ = _open_member(zf, "scores", path)
            fp.close()
    except (OSError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a grasp label file ({exc})") from None
    if len(shape) != 4:
        raise InputError(path, f"scores: expected (Np, V, A, D), got {shape}")
    return tuple(int(v) for v in shape)


def _label_zip(path: Path) -> zipfile.ZipFile:
    """A label file opened as the ZIP archive it is, or an error naming it."""
    try:
        return zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a grasp label file ({exc})") from None


def _rows(fp, shape: tuple[int, ...], dtype: np.dtype, count: int, path: Path,
          name: str) -> np.ndarray:
    """The next ``count`` rows of the open ``.npy`` member ``name`` of ``shape`` and ``dtype``
    of the label file ``path``; a damaged or short member is an error naming both."""
    size = count * int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
    try:
        data = fp.read(size)
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError) as exc:
        raise InputError(path, f"{name}: damaged ({exc})") from None
    if len(data) != size:
        raise InputError(path, f"{name}: ends {size - len(data)} bytes short of its header's "
                         f"shape {tuple(shape)}")
    return np.frombuffer(data, dtype).reshape(count, *shape[1:])


def iter_label_blocks(path: Path, block_points: int) -> Iterator[GraspLabels]:
    """Read a label file block by block of points (bounded memory, also for compressed npz)."""
    path = Path(path)
    with _label_zip(path) as zf:
        _require_format(zf, path)
        members = {}
        try:
            for name in ("points", *LABEL_ARRAYS):  # inside the try: close what was opened
                members[name] = _open_member(zf, name, path)
            _check(path, {name: _Shape(shape, dtype)
                          for name, (_, shape, dtype) in members.items()})
            levels = _read_member(zf, "friction_levels", path)
            total = members["points"][1][0]
            for start in range(0, total, block_points):
                count = min(block_points, total - start)
                block = {name: _rows(fp, shape, dtype, count, path, name)
                         for name, (fp, shape, dtype) in members.items()}
                _check_scores(path, block["scores"], levels)
                yield GraspLabels(**block)
        finally:
            for fp, _, _ in members.values():
                fp.close()


def iter_member_blocks(path: Path, name: str, block_points: int) -> Iterator[np.ndarray]:
    """One per-point array of a label file (``points`` or one of ``LABEL_ARRAYS``), block by
    block of ``block_points`` points, as :func:`iter_label_blocks` reads it (bounded memory:
    a writer can stream it on member by member)."""
    path = Path(path)
    with _label_zip(path) as zf:
        fp, shape, dtype = _open_member(zf, name, path)
        with fp:
            for start in range(0, shape[0], block_points):
                yield _rows(fp, shape, dtype, min(block_points, shape[0] - start), path, name)


@dataclass
class _Shape:
    """A stand-in carrying only ``shape``, ``dtype`` and ``ndim`` (checks before reading)."""

    shape: tuple[int, ...]
    dtype: np.dtype

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]


def write_graspness(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write a frame's ``_graspness.npz`` (keys as in the module docstring), deterministic.

    zlib level 1: one is written per frame, and level 6 took three times as long for files ~7 %
    smaller (the maps are mostly NaN runs, which any level packs).
    """
    write_npz(path, [Streamed(name, np.asarray(a).dtype, np.shape(a), iter([np.asarray(a)]),
                              level=1) for name, a in arrays.items()])


def read_graspness(path: Path) -> dict[str, np.ndarray]:
    """A frame's ``_graspness.npz`` as a dict of arrays."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a graspness file ({exc})") from None

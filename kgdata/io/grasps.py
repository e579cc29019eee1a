"""Grasp labels and graspness: the outputs of ``kgdata grasp objects`` and ``grasp scenes``.

Object labels, one file per instance, GraspNet-1Billion's ``<obj>_labels.npz`` layout::

    <out>/<category>/<instance>.npz
        points     (Np, 3) float32   grasp points, metric object frame (NOCS axes, metres:
                                     NOCS coordinates times the instance's metric diagonal)
        offsets    (Np, V, A, D, 3) float32  [in-plane angle (rad), depth (m), width (m)]
        collision  (Np, V, A, D) bool  the gripper hits the object itself, or holds too little
                                       of it between the fingers (or has no contacts)
        scores     (Np, V, A, D) float32  smallest friction coefficient mu in {0.1, ..., 1.0}
                                          of a force-closure grasp; -1 when none
    <out>/<category>/<instance>.json   provenance: ``format`` ("kgdata-grasp-label/1"),
        ``model`` (folder), ``metric_diagonal``, ``gripper`` (the full config), ``grid``
        (``views``, ``angles``, ``depths``, ``friction_levels``, ``contact_depth``), ``counts``
        (``points``, ``candidates``, ``collision_free``, ``per_mu`` {level: collision-free
        candidates}), ``warnings``, ``input_hash`` (an unchanged instance is skipped on rerun),
        ``seconds``; written last, so its presence marks a complete label
    <out>/<category>/<instance>.png    the best collision-free grasps drawn on the object
    <out>/summary.json                 the run report and the counts per mu level

Candidate (i, v, k, j): grasp point i, approach ``-fibonacci_views(V)[v]``, in-plane angle
``k*pi/A``, depth ``depths[j]``; rotation as GraspNet's ``batch_viewpoint_params_to_matrix``
(:func:`kgdata.grasp.candidates.grasp_rotations`); grasp frame x approach, y closing, z height.
The npz is deterministic (fixed zip timestamps) and written by streaming blocks of points, so
labels larger than memory can be written; :func:`iter_label_blocks` reads them back the same way.

Scene labels, per frame of a NOCS scene folder::

    <out>/<scene:05d>/<frame:04d>_collision.npz
        inst_ids   (K,) int32    instance ids (``_label.json``) of the labelled instances
        arr_<k>    (Np_k, V, A, D) bool  instance k's candidates colliding with the other
                                         objects or the table, or with the object itself
                                         (GraspNet's ``collision_labels`` per object)
    <out>/<scene:05d>/<frame:04d>_graspness.npz
        label_points     (L, 3) float32  label points of every instance, camera frame (m)
        label_graspness  (L,) float32    s_i in [0, 1] (seed paper eq. 6)
        label_instance   (L,) int32      instance id of each label point
        pixels           (M, 2) int32    (row, col) of the observed points
        points           (M, 3) float32  observed points, depth back-projected, camera frame
        graspness        (M,) float32    s of the nearest label point of the same instance
        instance         (M,) int32      instance id of each observed point
        distance         (M,) float32    distance (m) to that nearest label point
        graspness_map    (H, W) float32  per pixel; NaN where there is no observed point
        mu_max           () float32      the threshold used
    <out>/<scene:05d>/<frame:04d>_graspness.png   heat map over the colour image
    <out>/report.json                             the run report
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kgdata.errors import InputError
from kgdata.io.atomic import atomic_path

LABEL_FORMAT = "kgdata-grasp-label/1"
LABEL_ARRAYS = ("offsets", "collision", "scores")
_DTYPES = {"points": np.float32, "offsets": np.float32, "collision": np.bool_,
           "scores": np.float32}
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


@dataclass
class GraspLabels:
    """One instance's labels (see the module docstring for shapes)."""

    points: np.ndarray
    offsets: np.ndarray
    collision: np.ndarray
    scores: np.ndarray


def _entry(zf: zipfile.ZipFile, name: str):
    info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    return zf.open(info, "w", force_zip64=True)


def _write_header(fp, dtype: np.dtype, shape: tuple[int, ...]) -> None:
    np.lib.format.write_array_header_2_0(
        fp, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
             "shape": tuple(int(s) for s in shape)})


def write_npz_streamed(path: Path, arrays: Sequence[tuple[str, np.dtype, tuple[int, ...],
                                                          Iterator[np.ndarray]]]) -> None:
    """Write an ``.npz`` whose arrays arrive in blocks along their first axis, atomically.

    ``arrays``: ``(name, dtype, shape, blocks)``; the blocks of each array are C-ordered and
    their first-axis lengths add up to ``shape[0]``. Readable by ``numpy.load``.
    """
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", allowZip64=True) as zf:
        for name, dtype, shape, blocks in arrays:
            rows = 0
            with _entry(zf, name) as fp:
                _write_header(fp, dtype, shape)
                for block in blocks:
                    block = np.asarray(block, dtype=dtype, order="C")
                    if block.ndim == 0:  # a scalar array comes whole
                        fp.write(block.tobytes())
                        rows = None
                        continue
                    if block.shape[1:] != tuple(shape[1:]):
                        raise ValueError(f"{name}: block shape {block.shape} does not fit {shape}")
                    rows += len(block)
                    fp.write(block.tobytes())
            if rows is not None and rows != shape[0]:
                raise ValueError(f"{name}: blocks hold {rows} rows, expected {shape[0]}")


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
                       parts: Sequence[Mapping[str, np.ndarray] | Path]) -> None:
    """Write an instance's labels from consecutive blocks of points.

    Parameters
    ----------
    points
        (Np, 3) grasp points.
    parts
        In point order, mappings or ``.npz`` files (:func:`write_label_part`) with ``offsets``,
        ``collision`` and ``scores`` of consecutive points; only one block is in memory at a time.
    """
    points = np.asarray(points, np.float32)
    first = {name: _part_array(parts[0], name) for name in LABEL_ARRAYS} if parts else None
    grid = first["scores"].shape[1:] if first else (0, 0, 0)
    arrays = [("points", np.float32, points.shape, iter([points]))]
    for name in LABEL_ARRAYS:
        shape = (len(points), *grid, *((3,) if name == "offsets" else ()))
        arrays.append((name, _DTYPES[name], shape, _part_blocks(parts, name)))
    write_npz_streamed(path, arrays)


def write_label_part(path: Path, offsets: np.ndarray, collision: np.ndarray,
                     scores: np.ndarray) -> None:
    """One block of labels (an intermediate file of the object stage), uncompressed."""
    buffer = io.BytesIO()
    np.savez(buffer, offsets=offsets.astype(np.float32), collision=collision.astype(bool),
             scores=scores.astype(np.float32))
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())


def _check(path: Path, arrays: dict[str, np.ndarray]) -> None:
    points, scores = arrays["points"], arrays["scores"]
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(path, f"points: expected (Np, 3), got {points.shape}")
    if scores.ndim != 4 or len(scores) != len(points):
        raise InputError(path, f"scores: expected (Np, V, A, D) with Np = {len(points)}, got "
                         f"{scores.shape}")
    if arrays["collision"].shape != scores.shape or arrays["offsets"].shape != (*scores.shape, 3):
        raise InputError(path, "offsets/collision do not match the shape of scores")


def read_grasp_labels(path: Path) -> GraspLabels:
    """Read a whole label file (GraspNet layout; see the module docstring)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in ("points", *LABEL_ARRAYS)}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a grasp label file ({exc})") from None
    _check(path, arrays)
    return GraspLabels(**arrays)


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


def label_grid(path: Path) -> tuple[int, int, int, int]:
    """``(Np, V, A, D)`` of a label file, from its ``scores`` header (nothing else is read)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            fp, shape, _ = _open_member(zf, "scores", path)
            fp.close()
    except (OSError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a grasp label file ({exc})") from None
    if len(shape) != 4:
        raise InputError(path, f"scores: expected (Np, V, A, D), got {shape}")
    return tuple(int(v) for v in shape)


def iter_label_blocks(path: Path, block_points: int) -> Iterator[GraspLabels]:
    """Read a label file block by block of points (bounded memory, also for compressed npz)."""
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a grasp label file ({exc})") from None
    with zf:
        members = {}
        try:
            for name in ("points", *LABEL_ARRAYS):  # inside the try: close what was opened
                members[name] = _open_member(zf, name, path)
            _check(path, {name: _Shape(shape) for name, (_, shape, _) in members.items()})
            total = members["points"][1][0]
            for start in range(0, total, block_points):
                count = min(block_points, total - start)
                block = {}
                for name, (fp, shape, dtype) in members.items():
                    size = count * int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
                    block[name] = np.frombuffer(fp.read(size), dtype).reshape(count, *shape[1:])
                yield GraspLabels(**block)
        finally:
            for fp, _, _ in members.values():
                fp.close()


@dataclass
class _Shape:
    """A stand-in carrying only ``shape`` and ``ndim`` (shape checks before reading)."""

    shape: tuple[int, ...]

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]


def write_graspness(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write a frame's ``_graspness.npz`` (keys as in the module docstring), deterministic."""
    write_npz_streamed(path, [(name, np.asarray(a).dtype, np.shape(a), iter([np.asarray(a)]))
                              for name, a in arrays.items()])


def read_graspness(path: Path) -> dict[str, np.ndarray]:
    """A frame's ``_graspness.npz`` as a dict of arrays."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(path, f"not a graspness file ({exc})") from None

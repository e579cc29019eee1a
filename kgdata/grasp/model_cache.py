"""What the ``grasp scenes`` stage needs of a model that does not depend on the frame.

- :class:`CandidateTable`: the testable candidates of a label file (force closure at some mu
  level and free of the object itself), a few bytes each instead of the full (Np, V, A, D)
  grids, so a frame reads megabytes, not the labels' gigabytes.
- The model's :class:`~kgdata.mesh.distance_field.DistanceField` and
  :class:`~kgdata.mesh.triangle_grid.TriangleGrid` in its NOCS frame (scaled per instance), for
  the fast collision path.

All are made once per model: kept in a per-process LRU (bounded count) and on disk under the
stage's ``<out>/cache/<category>/<instance>.npz``, keyed by the label's and the model's input
hashes, so workers on other machines share them through the output folder (the triangle grid,
~10 ms to make, is kept in memory only). Format of the
cache file (uncompressed ``.npz``, written atomically)::

    key        () str            what it was made from (stale keys are rebuilt)
    points     (Np, 3) float32   label points (metric at the labelled size)
    shape      (4,) int64        (Np, V, A, D) of the label grid
    point      (C,) int32        candidate's label point
    rotation   (C,) int32        v * A + a
    depth      (C,) int8         depth index
    width      (C,) float32      opening (m)
    score      (C,) float32      mu label
    views (V, 3), angles (A,), depths (D,) float64   the label grid
    field_values (X, Y, Z) float32, field_origin (3,), field_spacing (), field_slack (2,),
    field_bounds (2, 3)          the NOCS-frame distance field
"""

from __future__ import annotations

import functools
import io
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import trimesh

import kgdata
from kgdata.compiled import listen
from kgdata.errors import InputError
from kgdata.grasp.candidates import grasp_rotations
from kgdata.io.atomic import atomic_path
from kgdata.io.grasps import iter_label_blocks, read_label_grid
from kgdata.io.hashing import input_hash
from kgdata.io.npz import SparseBool
from kgdata.mesh.distance_field import DistanceField, distance_field
from kgdata.mesh.triangle_grid import TriangleGrid, triangle_grid

listen()  # count this process's compilations of the kernel below

#: NOCS-frame spacing and margin of the models' distance fields (a 0.2 m object: 0.8 mm).
FIELD_SPACING = 0.004
FIELD_MARGIN = 0.02
#: NOCS-frame cell of the models' triangle grids (a 0.2 m object: 5 mm).
GRID_SPACING = 0.025


@dataclass(frozen=True)
class CandidateTable:
    """The testable candidates of one label file, in the order of their flat grid index, and
    the file's grid (``views``, ``angles``, ``depths``: what ``rotation`` and ``depth``
    index)."""

    points: np.ndarray
    shape: tuple[int, int, int, int]
    point: np.ndarray
    rotation: np.ndarray
    depth: np.ndarray
    width: np.ndarray
    score: np.ndarray
    views: np.ndarray
    angles: np.ndarray
    depths: np.ndarray

    @functools.cached_property
    def rotations(self) -> np.ndarray:
        """(V * A, 3, 3) float64 object-frame grasp rotations, indexed by ``rotation``."""
        return grasp_rotations(self.views, self.angles).reshape(-1, 3, 3)

    @property
    def flat_index(self) -> np.ndarray:
        """(C,) int64 index into the flattened (Np, V, A, D) grid."""
        return self.free_index(np.zeros(len(self.point), bool))

    def free_index(self, hit: np.ndarray) -> np.ndarray:
        """(K,) int64 flat indices (as :attr:`flat_index`, sorted) of the candidates whose
        (C,) bool ``hit`` is False."""
        return _flat_index(self.point, self.rotation, self.depth,
                           np.ascontiguousarray(hit, np.bool_), self.shape[1] * self.shape[2],
                           self.shape[3])

    def collision_grid(self, name: str, hit: np.ndarray) -> SparseBool:
        """GraspNet's per-object collision grid (Np, V, A, D), as the ``.npz`` member
        ``name``: True everywhere but at the candidates with force closure that are free of
        the object and of the scene ((C,) bool ``hit`` False)."""
        return SparseBool(name, self.shape, self.free_index(hit), fill=True)

    def subset(self, rows: np.ndarray) -> CandidateTable:
        """The candidates at ``rows`` (a boolean mask or sorted indices), same points."""
        return CandidateTable(self.points, self.shape, self.point[rows], self.rotation[rows],
                              self.depth[rows], self.width[rows], self.score[rows], self.views,
                              self.angles, self.depths)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.points, self.point, self.rotation, self.depth,
                                      self.width, self.score))


@numba.njit(cache=True)
def _flat_index(point, rotation, depth, hit, per_point, n_depths):
    """The flat indices of the candidates without a hit, in one branch-free pass (each is
    stored, and kept by the next when it has a hit; numpy's int64 temporaries and mask took
    ~1.4 ms an instance)."""
    out = np.empty(len(point) + 1, np.int64)
    k = 0
    for c in range(len(point)):
        out[k] = (np.int64(point[c]) * per_point + rotation[c]) * n_depths + depth[c]
        k += not hit[c]
    return out[:k]


def candidate_table(path: Path, block_points: int = 256) -> CandidateTable:
    """The candidates with force closure and no self-collision of a label file (streamed)."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("points", "point", "rotation",
                                                          "depth", "width", "score")}
    grid = read_label_grid(path)
    n_angles = len(grid.angles)
    start = 0
    shape = None
    for block in iter_label_blocks(path, block_points):
        shape = block.scores.shape
        i, v, a, d = np.nonzero((block.scores > 0) & ~block.collision)
        parts["points"].append(block.points)
        parts["point"].append((i + start).astype(np.int32))
        parts["rotation"].append((v * n_angles + a).astype(np.int32))
        parts["depth"].append(d.astype(np.int8))
        parts["width"].append(block.offsets[i, v, a, d, 2].astype(np.float32))
        parts["score"].append(block.scores[i, v, a, d].astype(np.float32))
        start += len(block.points)
    if shape is None:
        raise InputError(path, "points: the label file has no grasp points")
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    return CandidateTable(shape=(start, *shape[1:]), views=grid.views, angles=grid.angles,
                          depths=grid.depths, **arrays)


def model_field(mesh: trimesh.Trimesh) -> DistanceField:
    """The NOCS-frame distance field of a model's mesh."""
    return distance_field(mesh, FIELD_SPACING, FIELD_MARGIN)


def _key(label: Path | None, label_hash: str | None, model_hash: str | None) -> str:
    return input_hash({"kgdata_version": kgdata.__version__, "label": label_hash,
                       "model": model_hash, "field": [FIELD_SPACING, FIELD_MARGIN],
                       "has_label": label is not None})


def _save(path: Path, key: str, table: CandidateTable | None, field: DistanceField) -> None:
    arrays: dict[str, np.ndarray] = {"key": np.asarray(key)}
    if table is not None:
        arrays.update(points=table.points, shape=np.asarray(table.shape, np.int64),
                      point=table.point, rotation=table.rotation, depth=table.depth,
                      width=table.width, score=table.score, views=table.views,
                      angles=table.angles, depths=table.depths)
    arrays.update(field_values=field.values, field_origin=field.origin,
                  field_spacing=np.asarray(field.spacing),
                  field_slack=np.asarray([field.slack_low, field.slack_high]),
                  field_bounds=field.surface_bounds)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())


def _load(path: Path, key: str,
          with_table: bool) -> tuple[CandidateTable | None, DistanceField] | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            table = None
            if with_table:
                table = CandidateTable(data["points"], tuple(int(s) for s in data["shape"]),
                                       *(data[name] for name in (
                                           "point", "rotation", "depth", "width", "score",
                                           "views", "angles", "depths")))
            slack = data["field_slack"]
            field = DistanceField(data["field_origin"], float(data["field_spacing"]),
                                  data["field_values"], float(slack[0]), float(slack[1]),
                                  data["field_bounds"])
            return table, field
    except (OSError, KeyError, ValueError):
        return None  # missing, partial or from another layout: rebuilt


class ModelCache:
    """Per-process LRU of candidate tables and NOCS distance fields, backed by files.

    Parameters
    ----------
    folder
        Where the cache files live (``<out>/cache``); ``None``: memory only.
    max_models
        Models kept in memory (bounds a worker's memory: see :attr:`nbytes`).
    """

    def __init__(self, folder: Path | None, max_models: int = 16):
        self.folder = None if folder is None else Path(folder)
        self.max_models = max_models
        self._items: OrderedDict[str, tuple] = OrderedDict()
        self.built = 0

    @property
    def nbytes(self) -> int:
        """Bytes held in memory now."""
        return sum((t.nbytes if t is not None else 0) + f.values.nbytes + g.nbytes
                   for t, f, g, _ in self._items.values())

    def get(self, name: str, mesh_loader, label: Path | None, label_hash: str | None,
            model_hash: str | None) -> tuple[CandidateTable | None, DistanceField, TriangleGrid]:
        """``(table or None without labels, field, triangle grid)`` of model ``name``
        (``<category>/<instance>``); ``mesh_loader()`` gives its NOCS mesh."""
        key = _key(label, label_hash, model_hash)
        cached = self._items.get(name)
        if cached is not None and cached[3] == key:
            self._items.move_to_end(name)
            return cached[:3]
        path = None if self.folder is None else self.folder / f"{name}.npz"
        loaded = None if path is None else _load(path, key, label is not None)
        if loaded is None:
            table = candidate_table(label) if label is not None else None
            field = model_field(mesh_loader())
            self.built += 1
            if path is not None:
                _save(path, key, table, field)
        else:
            table, field = loaded
        mesh = mesh_loader()
        grid = triangle_grid(mesh.vertices, mesh.faces, GRID_SPACING)
        self._items[name] = (table, field, grid, key)
        while len(self._items) > self.max_models:
            self._items.popitem(last=False)
        return table, field, grid

"""Normalised object models: the output of ``kgdata normalize``.

Layout, one folder per instance::

    <out>/<category>/<instance>/
        model.obj    the mesh in the canonical NOCS frame: y up, centred at the tight bbox
                     centre, bbox diagonal 1 (vertices and faces only; no materials)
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
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from kgdata.errors import InputError
from kgdata.io.atomic import write_json, write_npy, write_text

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
        """The NOCS-frame mesh from ``model.obj``."""
        return trimesh.load(self.path / "model.obj", process=False, force="mesh")


def format_bbox(vertices: np.ndarray) -> str:
    """``bbox.txt`` text for (V, 3) vertices: max corner then min corner, 18 significant digits."""
    rows = [vertices.max(axis=0), vertices.min(axis=0)]
    return "".join(" ".join(f"{v:.18e}" for v in row) + "\n" for row in rows)


def write_model(folder: Path, mesh: trimesh.Trimesh, points: np.ndarray, meta: dict) -> None:
    """Write one normalised instance; ``meta.json`` goes last as the completion marker."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "meta.json").unlink(missing_ok=True)  # the instance is incomplete until rewritten
    obj_text = trimesh.exchange.obj.export_obj(
        mesh, include_normals=False, include_color=False, include_texture=False, digits=8,
        header=None)
    write_text(folder / "model.obj", obj_text)
    write_text(folder / "bbox.txt", format_bbox(np.asarray(mesh.vertices)))
    write_npy(folder / "points.npy", np.asarray(points, dtype=np.float32))
    write_json(folder / "meta.json", meta)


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

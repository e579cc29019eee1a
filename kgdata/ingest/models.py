"""One released model written as a normalised model folder (a unit of the ingest stage).

``<out>/models/<category>/<model_id>/`` in :mod:`kgdata.io.models`' layout: ``model.obj`` in
kgdata's NOCS frame (:func:`kgdata.io.nocs_release.read_release_model`: CAMERA's z mirror
undone, REAL's metric model divided by its diagonal; not re-centred, so the NOCS maps rendered
from it still hold), ``bbox.txt``, ``points.npy`` (``model_points`` area-weighted samples
thinned by farthest point sampling, with normals) and ``meta.json``. ``meta.json`` keeps its
documented keys; ``units.source`` is ``given`` for REAL (``metric_diagonal`` the norm of its
``.txt`` extents) and ``typical-size`` for CAMERA, whose models carry no units (its
``metric_diagonal`` is the category's typical one; the frames' poses carry the real scale).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

import kgdata
from kgdata.batch.units import UnitResult
from kgdata.categories import category as lookup_category
from kgdata.config import IngestNocsConfig
from kgdata.ingest import STAGE
from kgdata.io.hashing import sha256_file
from kgdata.io.models import MODEL_FORMAT, read_meta, write_model
from kgdata.io.nocs_release import read_release_model
from kgdata.mesh.sample import sample_points_with_normals
from kgdata.seeding import unit_rng


@dataclass(frozen=True)
class ModelUnit:
    """One released model to write into ``folder``."""

    category: str
    class_id: int
    model_id: str
    files: tuple[Path, ...]
    real: bool
    folder: Path
    config: IngestNocsConfig
    input_hash: str


def ingest_model(unit: ModelUnit) -> UnitResult:
    """Write one model folder (module docstring); ``skipped`` when its ``meta.json`` records
    the same input hash."""
    key = f"models/{unit.category}/{unit.model_id}"
    meta = read_meta(unit.folder)
    if meta is not None and meta.get("input_hash") == unit.input_hash:
        return UnitResult(key, "skipped")
    vertices, faces, diagonal = read_release_model(list(unit.files), unit.real)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    rng = unit_rng(unit.config.seed, STAGE, key)
    points = sample_points_with_normals(mesh, unit.config.model_points, rng)
    metric = diagonal if unit.real else lookup_category(unit.category).typical_diagonal
    extents = vertices.max(axis=0) - vertices.min(axis=0)
    raw_to_nocs = np.diag([1 / diagonal] * 3 + [1.0]) if unit.real else np.diag([1, 1, -1, 1.0])
    write_model(unit.folder, mesh, points, {
        "format": MODEL_FORMAT, "category": unit.category, "class_id": unit.class_id,
        "instance": unit.model_id,
        "source": {"root": str(unit.files[0].parent),
                   "files": [{"path": p.name, "sha256": sha256_file(p)} for p in unit.files],
                   "ignored": {}},
        "units": {"units": "m" if unit.real else "unitless", "scale_to_m": metric,
                  "source": "given" if unit.real else "typical-size"},
        "metric_extents": (extents * metric).tolist(), "metric_diagonal": metric,
        "raw_to_nocs": raw_to_nocs.tolist(),
        "orientation": {"method": "released", "rotation": np.eye(3).tolist()},
        "repairs": [], "watertight": bool(mesh.is_watertight), "vertices": len(vertices),
        "faces": len(faces), "points": len(points), "warnings": [],
        "input_hash": unit.input_hash, "kgdata_version": kgdata.__version__})
    return UnitResult(key, "done")

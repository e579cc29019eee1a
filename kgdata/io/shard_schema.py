"""The shard schema (:mod:`kgdata.io.shards` documents the layout beside its writer): its
constants, and the checks that hold an untrusted shard folder to it before a reader uses it.

Everything a reader takes from disk goes through one of these: the index (shard names, splits,
counts, sources), a shard's root attributes, each dataset's dtype and shape, and the documented
value ranges of the metadata (whole arrays) and of each sample read. Each raises
:class:`~kgdata.errors.InputError` naming the file, the field and the value.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from kgdata.errors import InputError

SHARD_FORMAT = "kgdata-shard/1"
INDEX_FORMAT = "kgdata-shard-index/1"
SCHEMA_VERSION = 2  # 2: graspable per point (the frame's label)
INDEX_NAME = "index.json"
SPLITS = ("train", "val")

#: Per-sample arrays stored one chunk per sample: name -> (shape given S, P), dtype.
ARRAY_FIELDS: dict[str, tuple[Any, str]] = {
    "rgb": (lambda s, p: (s, s, 3), "uint8"),
    "choose": (lambda s, p: (p,), "int32"),
    "pixels": (lambda s, p: (p, 2), "uint16"),
    "points": (lambda s, p: (p, 3), "float32"),
    "nocs": (lambda s, p: (p, 3), "float32"),
    "graspness": (lambda s, p: (p,), "float32"),
    "graspable": (lambda s, p: (p,), "bool"),
}
#: Per-sample metadata stored as whole arrays: name -> dtype (``str`` for strings).
META_FIELDS: dict[str, str] = {
    "key": "str", "scene": "int32", "frame": "int32", "inst_id": "uint8", "class_id": "uint8",
    "model_id": "str", "model_index": "int32", "sRT": "float64", "scale": "float64",
    "size": "float32", "metric_size": "float32", "bbox": "int32", "window": "int32",
    "intrinsics": "float64", "handle_visible": "int8",
}
#: Per-sample source name (N,) str, stored by a run of several sources only; a shard without
#: it holds samples of :data:`DEFAULT_SOURCE`.
SOURCE_FIELD = "source"
DEFAULT_SOURCE = "kgdata"


def check_index_shards(path: Path, index: dict[str, Any]) -> None:
    """The ``shards`` of an index are untrusted: each ``name`` a plain ``.h5`` file name inside
    the folder (no ``..``, no folder, not absolute, not hidden), ``split`` known, ``count`` a
    non-negative integer; the totals in ``splits`` and ``counts`` those of the shards listed.
    Raises :class:`InputError` naming the file and the field."""
    shards = index.get("shards")
    if not isinstance(shards, list):
        raise InputError(path, "shards: not a list")
    seen: set[str] = set()
    for number, shard in enumerate(shards):
        where = f"shards[{number}]"
        if not isinstance(shard, dict):
            raise InputError(path, f"{where}: not an object")
        name = shard.get("name")
        if (not isinstance(name, str) or not name.endswith(".h5") or name.startswith(".")
                or name != Path(name).name or "\\" in name or name in seen):
            raise InputError(path, f"{where}.name {name!r}: not a plain .h5 file name inside "
                             "the shard folder (or listed twice)")
        seen.add(name)
        if shard.get("split") not in SPLITS:
            raise InputError(path, f"{where}.split {shard.get('split')!r}: not one of {SPLITS}")
        count = shard.get("count")
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise InputError(path, f"{where}.count {count!r}: not a non-negative integer")
    check_index_sources(path, index)
    splits, counts = index.get("splits", {}), index.get("counts", {})
    for key, table in (("splits", splits), ("counts", counts)):
        if not isinstance(table, dict) or not all(isinstance(splits.get(s, {}), dict)
                                                  for s in SPLITS):
            raise InputError(path, f"{key}: not an object of splits")
    for split in SPLITS:  # totals the index states must be those of the shards it lists
        total = sum(s["count"] for s in shards if s["split"] == split)
        for key, stated in ((f"splits.{split}.count", splits.get(split, {}).get("count", total)),
                            (f"counts.{split}", counts.get(split, total))):
            if stated != total:
                raise InputError(path, f"{key} {stated!r}: the {split} shards listed hold "
                                 f"{total}")


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def is_weight(value: Any) -> bool:
    """Whether ``value`` is a source weight: a finite number > 0 (a bool is not one)."""
    return (isinstance(value, int | float) and not isinstance(value, bool)
            and bool(np.isfinite(value)) and value > 0)


def check_index_sources(path: Path, index: dict[str, Any]) -> None:
    """An index's ``sources`` (a run of several sources; absent otherwise) are untrusted: each a
    plain name with a finite ``weight`` > 0 and ``counts`` per split; each shard's ``sources``
    counts name listed sources and add up to its ``count``, and per split to the source's.
    Raises :class:`InputError` naming the file and the field."""
    sources, shards = index.get("sources"), index["shards"]
    if sources is None:
        if any("sources" in shard for shard in shards):
            raise InputError(path, "shards[].sources: given, but the index has no sources")
        return
    if not isinstance(sources, dict) or not sources:
        raise InputError(path, "sources: not an object of source names")
    for name, entry in sources.items():
        weight = entry.get("weight") if isinstance(entry, dict) else None
        if not is_weight(weight):
            raise InputError(path, f"sources.{name}.weight {weight!r}: not a finite number > 0")
        if not isinstance(entry.get("counts"), dict):
            raise InputError(path, f"sources.{name}.counts: not an object of splits")
    for number, shard in enumerate(shards):
        held = shard.get("sources")
        if not isinstance(held, dict) or not all(_count(v) for v in held.values()):
            raise InputError(path, f"shards[{number}].sources: not an object of counts")
        unknown = sorted(set(held) - set(sources))
        if unknown:
            raise InputError(path, f"shards[{number}].sources: {unknown[0]!r} is no source")
        if sum(held.values()) != shard["count"]:
            raise InputError(path, f"shards[{number}].sources: add up to {sum(held.values())}, "
                             f"the shard holds {shard['count']}")
    for name, entry in sources.items():
        for split in SPLITS:
            total = sum(s["sources"].get(name, 0) for s in shards if s["split"] == split)
            if entry["counts"].get(split, total) != total:
                raise InputError(path, f"sources.{name}.counts.{split} "
                                 f"{entry['counts'][split]!r}: the shards listed hold {total}")


#: Per-sample shape of the metadata datasets (after their N rows); the others are (N,).
META_SHAPES: dict[str, tuple[int, ...]] = {
    "sRT": (4, 4), "size": (3,), "metric_size": (3,), "bbox": (4,), "window": (4,),
    "intrinsics": (4,),
}
#: Farthest observed point a shard may hold along the optical axis (m): depth PNGs are uint16
#: millimetres. Points stored in millimetres land far beyond it and are refused.
MAX_DEPTH = 65.535
#: How far NOCS coordinates may stray outside [-0.5, 0.5] (float32 rounding).
NOCS_SLACK = 1e-4
#: How far ``sRT[:3, :3] / scale`` may be from a rotation (entries of R'R - I, det - 1).
ROTATION_SLACK = 1e-3


def _python(value: Any) -> Any:
    """An HDF5 attribute as a Python value (numpy scalars unwrapped)."""
    return value.item() if isinstance(value, np.generic) else value


def check_shard_header(path: Path, attrs: Any, listed: dict[str, Any]) -> None:
    """The root attributes of a shard against the schema and its ``index.json`` entry
    ``listed`` (``split``, ``count``): the file's own split and count decide, and an index that
    disagrees is refused, so it cannot move a shard between splits or change its count.

    Raises
    ------
    InputError
        Naming the file and the attribute.
    """
    format, version, split, count = (_python(attrs.get(name)) for name in
                                     ("format", "schema_version", "split", "count"))
    if format != SHARD_FORMAT:
        raise InputError(path, f"format is not {SHARD_FORMAT}")
    if not isinstance(version, int) or isinstance(version, bool) or version != SCHEMA_VERSION:
        raise InputError(path, f"schema_version {version!r} is not {SCHEMA_VERSION}: rebuild "
                         "the shards with this kgdata")
    if split not in SPLITS:
        raise InputError(path, f"split {split!r}: not one of {SPLITS}")
    if not _count(count):
        raise InputError(path, f"count {count!r}: not a non-negative integer")
    if split != listed["split"]:
        raise InputError(path, f"split: the file is a {split} shard, the index lists it as "
                         f"{listed['split']}")
    if count != listed["count"]:
        raise InputError(path, f"count: {count} samples, the index says {listed['count']}")


def _dtype_is(dataset: h5py.Dataset, dtype: str) -> bool:
    """Whether ``dataset`` stores ``dtype`` (``"str"``: UTF-8 or ASCII strings); either byte
    order."""
    if dtype == "str":
        return h5py.check_string_dtype(dataset.dtype) is not None
    want = np.dtype(dtype)
    return dataset.dtype.kind == want.kind and dataset.dtype.itemsize == want.itemsize


def check_layout(path: Path, name: str, dataset: h5py.Dataset, dtype: str,
                 shape: tuple[int | None, ...]) -> None:
    """Refuse a dataset whose dtype or shape is not the schema's (``None``: any length).

    Raises
    ------
    InputError
        Naming the file, the dataset, what it holds and what the schema says.
    """
    if not _dtype_is(dataset, dtype):
        raise InputError(path, f"{name}: stored as {dataset.dtype}, the schema says {dtype}")
    if len(dataset.shape) != len(shape) or any(want is not None and have != want for have, want
                                               in zip(dataset.shape, shape, strict=True)):
        schema = ", ".join("?" if want is None else str(want) for want in shape)
        raise InputError(path, f"{name}: shape {dataset.shape}, the schema says ({schema})")


def refuse_values(path: Path, name: str, values: np.ndarray, bad: np.ndarray, rule: str,
                  row: int | None = None) -> None:
    """Raise at the first ``bad`` entry of ``values`` (same shape): ``name: value at row r
    rule``. ``row``: the sample ``values`` belong to; ``None``: axis 0 counts the samples."""
    hits = np.argwhere(bad)
    if len(hits):
        first = tuple(hits[0])
        raise InputError(path, f"{name}: {values[first]} at row "
                         f"{first[0] if row is None else row} {rule}")


def check_finite(path: Path, name: str, values: np.ndarray, row: int | None = None) -> None:
    """Raise at the first NaN or infinite entry of ``values`` (as :func:`refuse_values`)."""
    refuse_values(path, name, values, ~np.isfinite(values), "is not finite", row)


def check_meta_values(path: Path, meta: dict[str, np.ndarray]) -> None:
    """The documented ranges of the per-sample metadata (whole arrays, in memory): poses, scales
    and sizes finite, ``scale > 0`` and ``sRT = [[scale * R, t], [0, 1]]`` with R a rotation,
    boxes with ends past their starts, focal lengths > 0, ``handle_visible`` in {-1, 0, 1}.

    Raises
    ------
    InputError
        Naming the file, the dataset, the value and its row.
    """
    for name in ("sRT", "scale", "size", "metric_size", "intrinsics"):
        check_finite(path, name, meta[name])
    scale, srt = meta["scale"], meta["sRT"]
    refuse_values(path, "scale", scale, scale <= 0, "is not > 0 (the metric bbox diagonal)")
    bottom = np.abs(srt[:, 3] - [0.0, 0.0, 0.0, 1.0]) > 0
    refuse_values(path, "sRT", srt[:, 3], bottom, "is not in the last row [0, 0, 0, 1]")
    rotation = srt[:, :3, :3] / scale[:, None, None]
    off = np.abs(np.einsum("nji,njk->nik", rotation, rotation) - np.eye(3)).max(axis=(1, 2))
    off = np.maximum(off, np.abs(np.linalg.det(rotation) - 1.0))
    refuse_values(path, "sRT", off, off > ROTATION_SLACK,
                  "is how far sRT[:3, :3] / scale is from a rotation (not scale x rotation)")
    for name in ("size", "metric_size"):
        refuse_values(path, name, meta[name], meta[name] < 0, "is negative")
    focal = meta["intrinsics"][:, :2]
    refuse_values(path, "intrinsics", focal, focal <= 0, "is not a focal length > 0")
    for name, starts, ends in (("bbox", [0, 1], [2, 3]), ("window", [0, 2], [1, 3])):
        box = meta[name].astype(np.int64)
        bad = (box[:, starts] < 0) | (box[:, ends] <= box[:, starts])
        refuse_values(path, name, box[:, starts], bad,
                      "is a start below 0 or not before its (exclusive) end")
    for name in ("scene", "frame"):
        refuse_values(path, name, meta[name], meta[name] < 0, "is negative")
    handle = meta["handle_visible"]
    refuse_values(path, "handle_visible", handle, ~np.isin(handle, (-1, 0, 1)),
                  "is not -1, 0 or 1")


def check_sample_values(path: Path, row: int, arrays: dict[str, np.ndarray], crop: int) -> None:
    """The documented ranges of one sample's per-sample arrays (those read): ``choose`` a pixel
    of the crop (0 .. S*S - 1), ``points`` finite with 0 < z <= :data:`MAX_DEPTH`, ``nocs`` in
    [-0.5, 0.5], ``graspness`` in [0, 1] or NaN (no grasp labels).

    Raises
    ------
    InputError
        Naming the file, the dataset, the value and the sample's row.
    """
    if "choose" in arrays:
        choose = arrays["choose"]
        refuse_values(path, "choose", choose, (choose < 0) | (choose >= crop * crop),
                      f"is not a pixel of the {crop}x{crop} crop (0..{crop * crop - 1})", row)
    if "points" in arrays:
        points = arrays["points"]
        check_finite(path, "points", points, row)
        depth = points[:, 2]
        refuse_values(path, "points", depth, (depth <= 0) | (depth > MAX_DEPTH),
                      f"is a depth (z, m) outside (0, {MAX_DEPTH}]: not metres in the camera "
                      "frame", row)
    if "nocs" in arrays:
        nocs = arrays["nocs"]
        check_finite(path, "nocs", nocs, row)
        refuse_values(path, "nocs", nocs, np.abs(nocs) > 0.5 + NOCS_SLACK,
                      "is outside [-0.5, 0.5]", row)
    if "graspness" in arrays:
        graspness = arrays["graspness"]
        refuse_values(path, "graspness", graspness,
                      np.isinf(graspness) | (graspness < 0) | (graspness > 1),
                      "is outside [0, 1] (NaN: no grasp labels)", row)

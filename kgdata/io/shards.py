"""Training shards: the output of ``kgdata shard``, read back with :class:`ShardReader`.

Layout::

    <out>/
        train-00000.h5 ...   training samples, ``per_shard`` per file (the last one the rest)
        val-00000.h5 ...     validation samples (whole scenes; see kgdata.shard.stage)
        index.json           written last: the shards, their counts and sha256, the split
        report.json          the run report (failures, samples left out and why)

One sample per visible instance per frame (SPD/SGPA/KGNet inputs; how the arrays are computed
is documented in :mod:`kgdata.shard.samples`). Shard file, schema version 2; N samples, S the
crop side, P the points per sample, M the model points, K the distinct models of the shard,
Np the prior points:

Root attributes: ``format`` ("kgdata-shard/1"), ``schema_version`` (2), ``split``, ``count``
(N), ``kgdata_version``, ``options`` (JSON of the ShardConfig).

Per-sample arrays, chunked one sample per chunk; ``rgb`` is stored raw, the others compressed
(``compression``: gzip level 1 by default, deterministic bytes; lzf or none)::

    rgb        (N, S, S, 3) uint8    colour crop of the window, resized, RGB
    choose     (N, P) int32          pixel of each point in the S x S crop (row * S + col)
    pixels     (N, P, 2) uint16      (row, col) of each point in the frame
    points     (N, P, 3) float32     observed points, camera frame (OpenCV), metres
    nocs       (N, P, 3) float32     their NOCS coordinates, in [-0.5, 0.5]
    graspness  (N, P) float32        per-point graspness s_i in [0, 1]; NaN without grasp labels
    graspable  (N, P) bool           the frame's graspable label of each point: its graspness
                                     min-max normalised over the frame's observed points
                                     exceeds the grasp scenes' ``graspable_threshold``
                                     (``graspable_map`` of the frame's ``_graspness.npz``,
                                     :mod:`kgdata.io.grasps`); false without grasp labels

Per-sample metadata, whole arrays (read into memory when a shard is opened)::

    key            (N,) str      "<scene:05d>/<frame:04d>/<inst_id>"
    scene, frame   (N,) int32
    inst_id        (N,) uint8    id in the frame's mask
    class_id       (N,) uint8    NOCS class id 1..6
    model_id       (N,) str      the label's model_id
    model_index    (N,) int32    row of /models
    sRT            (N, 4, 4) float64   NOCS frame -> camera (s = scale)
    scale          (N,) float64  s, the metric bbox diagonal (m)
    size           (N, 3) float32   NOCS-space bbox extents (diagonal 1; SPD ``sizes``)
    metric_size    (N, 3) float32   size * scale (m)
    bbox           (N, 4) int32  mask bbox [y1, x1, y2, x2], y2 and x2 exclusive
    window         (N, 4) int32  crop window [rmin, rmax, cmin, cmax], exclusive ends
    intrinsics     (N, 4) float64   fx, fy, cx, cy
    handle_visible (N,) int8     mugs: 1 handle visible, 0 not; -1 other categories
    source         (N,) str      the sample's scene source (a run of several sources only;
                                 without it every sample is of the source ``kgdata``)

Stored once per shard::

    models         (K, M, 3) float32   model points of the instances (NOCS frame)
    model_keys     (K,) str            their model folders as written in the labels
    priors/model   (6, Np, 3) float32  categorical models in SPD order (bottle, bowl, camera,
                                       can, laptop, mug): row class_id - 1
    priors/dpm     (6, 2, Np, 3) float32  DPMs (mean and std of the deltas), same rows
    priors attrs   ``categories``: JSON list of the rows that hold a prior (others are 0)

No timestamps are stored, so equal inputs give equal bytes. Files are written under a temporary
name and renamed into place.

``index.json``: ``format`` ("kgdata-shard-index/1"), ``schema_version``, ``kgdata_version``,
``options``, ``provenance`` (``scenes``, ``priors``, ``grasps`` folders, ``frames``,
``priors_sha256`` {category: sha256 of model.npy + dpm.npy bytes}), ``shards`` [{``name``,
``split``, ``count``, ``sha256``, ``bytes``, ``scenes``}], ``splits`` {split: {``count``,
``shards``, ``scenes``}}, ``counts`` {``samples``, ``train``, ``val``, ``left_out``}. A run of
several sources adds ``sources`` {name: {``weight``, ``counts`` {split: samples}}} and each
shard's ``sources`` {name: samples}; its ``provenance`` ``scenes`` and ``grasps`` are then
{source: folder}, and its scenes (in ``shards`` and ``splits``) ``<source>/<scene>``.
"""

from __future__ import annotations

import bisect
import copy
import io
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from kgdata.categories import SPD_ORDER
from kgdata.errors import InputError
from kgdata.io.atomic import write_bytes, write_json
from kgdata.io.hashing import sha256_file
from kgdata.io.shard_schema import (
    ARRAY_FIELDS,
    DEFAULT_SOURCE,
    INDEX_FORMAT,
    INDEX_NAME,
    META_FIELDS,
    META_SHAPES,
    SCHEMA_VERSION,
    SHARD_FORMAT,
    SOURCE_FIELD,
    SPLITS,
    check_finite,
    check_index_shards,
    check_layout,
    check_meta_values,
    check_sample_values,
    check_shard_header,
)

_STR = h5py.string_dtype("utf-8")


@dataclass
class ShardPriors:
    """The priors every shard carries.

    Attributes
    ----------
    model
        (6, Np, 3) float32 categorical models in SPD order (zeros where absent).
    dpm
        (6, 2, Np, 3) float32 DPMs in SPD order.
    categories
        Names of the rows that hold a prior.
    """

    model: np.ndarray
    dpm: np.ndarray
    categories: list[str]

    @classmethod
    def stack(cls, priors: dict[str, tuple[np.ndarray, np.ndarray]]) -> ShardPriors:
        """From ``{category: (model (Np, 3), dpm (2, Np, 3))}``; categories outside SPD order
        are left out. Raises ``ValueError`` when the categories' Np differ."""
        kept = {c: v for c, v in priors.items() if c in SPD_ORDER}
        sizes = {len(m) for m, _ in kept.values()}
        if len(sizes) > 1:
            raise ValueError(f"priors have different numbers of points: {sorted(sizes)}")
        points = sizes.pop() if sizes else 0
        model = np.zeros((len(SPD_ORDER), points, 3), np.float32)
        dpm = np.zeros((len(SPD_ORDER), 2, points, 3), np.float32)
        for row, name in enumerate(SPD_ORDER):
            if name in kept:
                model[row], dpm[row] = kept[name]
        return cls(model, dpm, [c for c in SPD_ORDER if c in kept])


#: Stored without a filter whatever ``compression`` says: deflate gains little on photographs,
#: and decompressing the colour crop would dominate the read time.
RAW_FIELDS = frozenset({"rgb"})


def _filters(compression: str) -> dict[str, Any]:
    if compression == "gzip":
        return {"compression": "gzip", "compression_opts": 1}
    if compression == "lzf":
        return {"compression": "lzf"}
    return {}


def _meta_array(name: str, values: list) -> np.ndarray:
    if name == SOURCE_FIELD or META_FIELDS[name] == "str":
        return np.array(values, dtype=object)
    return np.asarray(values, dtype=META_FIELDS[name])


def write_shard(path: Path, samples: Iterable[dict[str, Any]], capacity: int, crop: int,
                points: int, priors: ShardPriors, attrs: dict[str, Any],
                compression: str = "gzip", record_source: bool = False) -> int:
    """Write one shard atomically from a stream of samples (one decoded sample in memory at a
    time; the compressed file is built in memory and written in one go).

    Parameters
    ----------
    samples
        Dicts with every :data:`ARRAY_FIELDS` and :data:`META_FIELDS` entry except
        ``model_index``, plus ``model_key`` (str) and ``model`` ((M, 3) float32).
    capacity
        Most samples expected (the arrays are cut to the number that came).
    attrs
        ``split``, ``kgdata_version``, ``options`` (a dict).
    record_source
        Store each sample's ``source`` (str, in the samples) as :data:`SOURCE_FIELD` (a run
        of several sources; a run of the default source alone stores none).

    Returns
    -------
    The number of samples written.
    """
    meta: dict[str, list] = {name: [] for name in META_FIELDS}
    if record_source:
        meta[SOURCE_FIELD] = []
    models: dict[str, int] = {}
    model_arrays: list[np.ndarray] = []
    count = 0
    # The file is built in memory (one shard's compressed bytes) and written in one atomic
    # write: a full disk is then one OSError, never an HDF5 file half-flushed and crashing.
    buffer = io.BytesIO()
    with h5py.File(buffer, "w", track_order=False) as h5:
        arrays = {}
        for name, (shape, dtype) in ARRAY_FIELDS.items():
            sample_shape = shape(crop, points)
            arrays[name] = h5.create_dataset(
                name, shape=(max(capacity, 1), *sample_shape), maxshape=(None, *sample_shape),
                dtype=dtype, chunks=(1, *sample_shape), track_times=False,
                **_filters("none" if name in RAW_FIELDS else compression))
        for sample in samples:
            if sample["model_key"] not in models:
                models[sample["model_key"]] = len(model_arrays)
                model_arrays.append(np.asarray(sample["model"], np.float32))
            sample = {**sample, "model_index": models[sample["model_key"]]}
            if count >= len(arrays["rgb"]):
                for dataset in arrays.values():
                    dataset.resize(count + 1, axis=0)
            for name, dataset in arrays.items():
                dataset[count] = sample[name]
            for name, values in meta.items():
                values.append(sample[name])
            count += 1
        for dataset in arrays.values():
            dataset.resize(count, axis=0)
        for name, values in meta.items():
            data = _meta_array(name, values)
            is_str = name == SOURCE_FIELD or META_FIELDS[name] == "str"
            h5.create_dataset(name, data=data, dtype=_STR if is_str else None,
                              shape=data.shape if count else (0,), track_times=False)
        stack = np.stack(model_arrays) if model_arrays else np.zeros((0, 0, 3), np.float32)
        h5.create_dataset("models", data=stack, track_times=False)
        h5.create_dataset("model_keys", data=np.array(list(models), dtype=object), dtype=_STR,
                          shape=(len(models),), track_times=False)
        group = h5.create_group("priors", track_order=False)
        group.create_dataset("model", data=priors.model, track_times=False)
        group.create_dataset("dpm", data=priors.dpm, track_times=False)
        group.attrs["categories"] = json.dumps(priors.categories)
        h5.attrs["format"] = SHARD_FORMAT
        h5.attrs["schema_version"] = SCHEMA_VERSION
        h5.attrs["split"] = attrs["split"]
        h5.attrs["count"] = count
        h5.attrs["kgdata_version"] = attrs["kgdata_version"]
        h5.attrs["options"] = json.dumps(attrs["options"], sort_keys=True)
    write_bytes(path, buffer.getvalue())
    return count


def write_index(out_dir: Path, index: dict[str, Any]) -> None:
    """Write ``index.json`` (layout in the module docstring), adding format and schema."""
    write_json(Path(out_dir) / INDEX_NAME,
               {"format": INDEX_FORMAT, "schema_version": SCHEMA_VERSION, **index})


def read_index(path: Path) -> dict[str, Any]:
    """The parsed ``index.json`` of a shard folder (``path``: the folder or the file).

    Raises
    ------
    InputError
        Missing, unreadable, or of another format or schema version.
    """
    path = Path(path)
    path = path / INDEX_NAME if path.is_dir() else path
    try:
        index = json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise InputError(path, "missing (run kgdata shard first)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(path, f"cannot be read ({exc})") from None
    if index.get("format") != INDEX_FORMAT:
        raise InputError(path, f"format is not {INDEX_FORMAT}")
    if index.get("schema_version") != SCHEMA_VERSION:
        raise InputError(path, f"schema version {index.get('schema_version')} is not "
                         f"{SCHEMA_VERSION}: rebuild the shards with this kgdata")
    check_index_shards(path, index)
    return index



def open_hdf5(path: Path) -> h5py.File:
    """``path`` opened read-only without a chunk cache (samples are read once each, and many
    shards stay open). Raises :class:`InputError` when it is no HDF5 file."""
    try:
        return h5py.File(path, "r", rdcc_nbytes=0)
    except OSError as exc:
        raise InputError(path, f"cannot be opened as HDF5 ({exc})") from None


class _OpenShard:
    """One shard opened in this process: the HDF5 handle and the in-memory metadata, checked
    against the schema (module docstring) and the shard's ``index.json`` entry ``listed``.

    Dtypes, shapes and the metadata's values are checked here, at open; the per-sample arrays'
    values as each sample is read (:meth:`read`), so that opening reads no sample data.
    """

    def __init__(self, path: Path, listed: dict[str, Any]):
        self.path = path
        self.h5 = open_hdf5(path)
        try:
            self._load(path, listed)
            self._load_source(path, listed)
        except InputError:
            self.h5.close()
            raise
        except (KeyError, OSError, ValueError, TypeError) as exc:
            self.h5.close()
            raise InputError(path, f"not a readable kgdata shard ({type(exc).__name__}: "
                             f"{exc})") from None

    def _dataset(self, path: Path, name: str) -> h5py.Dataset:
        """A dataset of this file only: links to other files or objects are refused."""
        group, _, leaf = name.rpartition("/")
        parent = self.h5[group] if group else self.h5
        link = parent.get(leaf, getlink=True)
        if link is None:
            raise InputError(path, f"{name}: missing")
        if not isinstance(link, h5py.HardLink):
            raise InputError(path, f"{name}: a {type(link).__name__}, not a dataset of this "
                             "file (links are not followed)")
        dataset = parent[leaf]
        if not isinstance(dataset, h5py.Dataset):
            raise InputError(path, f"{name}: not a dataset")
        if dataset.is_virtual or dataset.external:
            raise InputError(path, f"{name}: stored in other files (not followed)")
        return dataset

    def _load(self, path: Path, listed: dict[str, Any]) -> None:
        check_shard_header(path, self.h5.attrs, listed)
        rows = int(self.h5.attrs["count"])
        if self.h5.get("priors", getlink=True).__class__ is not h5py.HardLink:
            raise InputError(path, "priors: not a group of this file (links are not followed)")
        self.arrays = {name: self._dataset(path, name) for name in ARRAY_FIELDS}
        for name in ("rgb", "choose"):
            if len(self.arrays[name].shape) < 2:
                raise InputError(path, f"{name}: shape {self.arrays[name].shape}, the schema "
                                 "says (N, S, S, 3) for rgb and (N, P) for choose")
        self.crop, points = self.arrays["rgb"].shape[1], self.arrays["choose"].shape[1]
        for name, (shape, dtype) in ARRAY_FIELDS.items():
            check_layout(path, name, self.arrays[name], dtype, (rows, *shape(self.crop, points)))
        datasets = {name: self._dataset(path, name) for name in META_FIELDS}
        for name, dataset in datasets.items():
            check_layout(path, name, dataset, META_FIELDS[name],
                         (rows, *META_SHAPES.get(name, ())))
        self.meta = {name: dataset.asstr()[()] if META_FIELDS[name] == "str" else dataset[()]
                     for name, dataset in datasets.items()}
        check_meta_values(path, self.meta)
        models = self._dataset(path, "models")
        check_layout(path, "models", models, "float32", (None, None, 3))
        self.models = models[()]
        prior_model, prior_dpm = self._dataset(path, "priors/model"), \
            self._dataset(path, "priors/dpm")
        check_layout(path, "priors/model", prior_model, "float32", (len(SPD_ORDER), None, 3))
        check_layout(path, "priors/dpm", prior_dpm, "float32",
                     (len(SPD_ORDER), 2, prior_model.shape[1], 3))
        self.prior_model, self.prior_dpm = prior_model[()], prior_dpm[()]
        for name, values in (("models", self.models), ("priors/model", self.prior_model),
                             ("priors/dpm", self.prior_dpm)):
            check_finite(path, name, values)
        try:
            self.categories = json.loads(self.h5["priors"].attrs.get("categories", "[]"))
        except (TypeError, ValueError):
            raise InputError(path, "priors.categories: not a JSON list") from None
        if not isinstance(self.categories, list):
            raise InputError(path, "priors.categories: not a JSON list")
        classes = self.meta["class_id"].astype(int)
        bad = np.flatnonzero((classes < 1) | (classes > len(SPD_ORDER)))
        if len(bad):
            raise InputError(path, f"class_id: {classes[bad[0]]} at row {bad[0]} is not a "
                             f"class 1..{len(SPD_ORDER)}")
        missing = sorted({SPD_ORDER[c - 1] for c in classes} - set(self.categories))
        if missing:
            raise InputError(path, f"class_id: no prior for {', '.join(missing)} "
                             "(priors.categories)")
        index = self.meta["model_index"].astype(np.int64)
        bad = np.flatnonzero((index < 0) | (index >= len(self.models)))
        if len(bad):
            raise InputError(path, f"model_index: {index[bad[0]]} at row {bad[0]} is not a row "
                             f"of models (0..{len(self.models) - 1})")

    def _load_source(self, path: Path, listed: dict[str, Any]) -> None:
        """``meta["source"]``: the :data:`SOURCE_FIELD` dataset, each name one of the index
        entry's ``sources`` with the count it says; :data:`DEFAULT_SOURCE` for a shard of a
        run of one source, which stores none (and whose index entry lists none)."""
        rows, held = len(self.meta["key"]), listed.get("sources")
        if held is None:
            if SOURCE_FIELD in self.h5:
                raise InputError(path, f"{SOURCE_FIELD}: stored, but the index lists no sources")
            self.meta[SOURCE_FIELD] = np.full(rows, DEFAULT_SOURCE, dtype=object)
            return
        dataset = self._dataset(path, SOURCE_FIELD)
        check_layout(path, SOURCE_FIELD, dataset, "str", (rows,))
        names = dataset.asstr()[()]
        for name in sorted(set(names) | set(held)):
            have = int(np.count_nonzero(names == name))
            if have != held.get(name, 0):
                raise InputError(path, f"{SOURCE_FIELD}: {have} samples of {name!r}, the index "
                                 f"says {held.get(name, 0)}")
        self.meta[SOURCE_FIELD] = names

    def read(self, row: int, fields: Iterable[str]) -> dict[str, np.ndarray]:
        """The per-sample arrays ``fields`` of sample ``row``, checked against their documented
        ranges (:func:`check_sample_values`); an unreadable chunk is an :class:`InputError`."""
        try:
            arrays = {field: self.arrays[field][row] for field in fields}
        except OSError as exc:
            raise InputError(self.path, f"sample {row}: cannot be read ({exc})") from None
        check_sample_values(self.path, row, arrays, self.crop)
        return arrays


def source_quotas(n: int, weights: list[float]) -> np.ndarray:
    """``n`` draws shared in proportion to ``weights`` (each > 0): (len(weights),) int64 summing
    to ``n``, the floors of ``n * w / sum(w)`` plus one for the largest remainders (first
    ones on ties)."""
    if not weights:
        return np.zeros(0, np.int64)
    exact = n * np.asarray(weights, np.float64) / float(np.sum(weights))
    quotas = np.floor(exact).astype(np.int64)
    extra = np.argsort(-(exact - quotas), kind="stable")[:n - int(quotas.sum())]
    quotas[extra] += 1
    return quotas


class ShardReader:
    """Random access to the samples of a shard folder.

    Parameters
    ----------
    root
        The shard folder (or its ``index.json``).
    split
        ``"train"``, ``"val"`` or ``None`` for every shard.
    fields
        Per-sample arrays to read (default all of :data:`ARRAY_FIELDS`); metadata, ``model``
        and, with ``priors``, ``prior`` (Np, 3) and ``dpm`` (2, Np, 3) come from memory.
    priors
        Add the sample's category prior and DPM.

    ``reader[i]`` is a dict of numpy arrays (strings for ``key`` and ``model_id``). HDF5 files
    are opened lazily in the process that reads and reopened after a fork, and a pickled reader
    carries no handles, so one reader can be handed to several worker processes (a torch
    ``DataLoader`` with ``num_workers``, a process pool).

    Shards are untrusted. The reader reads every listed shard's root attributes when it is made
    (:func:`check_shard_header`: the files' splits and counts, not the index's), checks dtypes,
    shapes and metadata values when it opens a shard, and each sample's arrays as it reads them
    (:func:`check_sample_values`); anything off the schema is one :class:`InputError` naming
    the file and the dataset, so the trainer formats never see a malformed array.
    """

    def __init__(self, root: Path, split: str | None = "train",
                 fields: Iterable[str] | None = None, priors: bool = True):
        if split is not None and split not in SPLITS:
            raise ValueError(f"split {split!r}: use one of {SPLITS} or None")
        root = Path(root)
        self.index = read_index(root)
        self.root = root if root.is_dir() else root.parent
        self.split = split
        self.fields = tuple(ARRAY_FIELDS if fields is None else fields)
        unknown = set(self.fields) - set(ARRAY_FIELDS)
        if unknown:
            raise ValueError(f"unknown fields {sorted(unknown)}: use {list(ARRAY_FIELDS)}")
        self.priors = priors
        for listed in self.index["shards"]:  # the files' own splits and counts decide
            with open_hdf5(self.root / listed["name"]) as h5:
                check_shard_header(self.root / listed["name"], h5.attrs, listed)
        self.shards = [s for s in self.index["shards"] if split is None or s["split"] == split]
        self._starts = np.cumsum([0] + [s["count"] for s in self.shards]).tolist()
        self._pid: int | None = None
        self._open: dict[int, _OpenShard] = {}

    def __len__(self) -> int:
        return self._starts[-1]

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_pid"], state["_open"] = None, {}
        return state

    def _shard(self, number: int) -> _OpenShard:
        if self._pid != os.getpid():  # a forked child must not use its parent's handles
            self._pid, self._open = os.getpid(), {}
        if number not in self._open:
            self._open[number] = _OpenShard(self.root / self.shards[number]["name"],
                                            self.shards[number])
        return self._open[number]

    def _locate(self, i: int) -> tuple[int, int]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range (0..{len(self) - 1})")
        i = i % len(self)
        number = bisect.bisect_right(self._starts, i) - 1
        return number, i - self._starts[number]

    def __getitem__(self, i: int) -> dict[str, Any]:
        number, row = self._locate(int(i))
        shard = self._shard(number)
        sample: dict[str, Any] = shard.read(row, self.fields)
        sample.update({name: values[row] for name, values in shard.meta.items()})
        sample["model"] = shard.models[sample["model_index"]]
        if self.priors:
            row_prior = int(sample["class_id"]) - 1
            sample["prior"] = shard.prior_model[row_prior]
            sample["dpm"] = shard.prior_dpm[row_prior]
        return sample

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for i in range(len(self)):
            yield self[i]

    @property
    def sources(self) -> dict[str, float]:
        """Source name -> weight, from the index (:data:`DEFAULT_SOURCE` of weight 1 for a run
        of one source)."""
        listed = self.index.get("sources") or {DEFAULT_SOURCE: {"weight": 1.0}}
        return {name: float(entry["weight"]) for name, entry in listed.items()}

    def sample_sources(self) -> np.ndarray:
        """(N,) str: the source of each sample of this reader, in index order (from the index's
        per-shard counts, checked against the files when each shard is opened)."""
        parts = []
        for shard in self.shards:
            held = shard.get("sources") or {DEFAULT_SOURCE: shard["count"]}
            parts.append(self._shard(self.shards.index(shard)).meta[SOURCE_FIELD]
                         if len(held) > 1 else np.full(shard["count"], next(iter(held)),
                                                       dtype=object))
        return np.concatenate(parts) if parts else np.zeros(0, dtype=object)

    def weighted_indices(self, n: int, seed: int) -> np.ndarray:
        """``n`` sample indices in which the sources appear in proportion to their weights
        (SPD's CAMERA : Real = 3 : 1 per epoch): (n,) int64, deterministic per ``seed``.

        Each source with samples in this reader gets ``n * weight / total`` draws (largest
        remainders round; sources without samples here are left out and the others share
        their weight); its indices are a random permutation of its samples, drawn without
        replacement while it lasts and then from a fresh permutation (cycling). The sources'
        draws are interleaved in a random order.
        """
        if n < 0:
            raise ValueError(f"n {n}: not a number of samples >= 0")
        rng = np.random.default_rng(seed)
        of_sample = self.sample_sources()
        present = [name for name in self.sources if np.any(of_sample == name)]
        if n and not present:
            raise ValueError("no samples to draw from")
        quotas = source_quotas(n, [self.sources[name] for name in present])
        order = rng.permutation(np.repeat(np.arange(len(present)), quotas))
        drawn = np.empty(n, np.int64)
        for number, name in enumerate(present):
            members = np.flatnonzero(of_sample == name)
            cycles = -(-quotas[number] // len(members))
            draws = np.concatenate([rng.permutation(members) for _ in range(cycles)] or
                                   [np.zeros(0, np.int64)])
            drawn[order == number] = draws[:quotas[number]]
        return drawn

    def torch_sampler(self, n: int, seed: int) -> Any:
        """A torch ``Sampler`` of :meth:`weighted_indices` (:class:`kgdata.io.trainer_torch.
        SourceWeightedSampler`; ``set_epoch`` draws anew per epoch)."""
        from kgdata.io.trainer_torch import SourceWeightedSampler

        return SourceWeightedSampler(self, n, seed)

    def verify(self) -> list[str]:
        """Shards whose sha256 differs from the index (empty when every file is intact)."""
        return [s["name"] for s in self.shards
                if not (self.root / s["name"]).is_file()
                or sha256_file(self.root / s["name"]) != s["sha256"]]

    def close(self) -> None:
        """Close the files this process opened."""
        if self._pid == os.getpid():
            for shard in self._open.values():
                shard.h5.close()
        self._open = {}

    def torch(self, format: str = "dict") -> Any:
        """This reader as a ``torch.utils.data.Dataset`` (:mod:`kgdata.io.trainer_torch`,
        which imports torch).

        ``format``: ``"dict"`` (default) the sample dicts with tensors for the arrays; ``"spd"``
        SPD's ``PoseDataset`` tuple, ``"kgnet"`` that tuple plus DPM, graspness and graspable
        label (:mod:`kgdata.io.trainer`).
        """
        from kgdata.io.trainer_torch import ShardDataset, TrainerDataset

        if format == "dict":
            return ShardDataset(self)
        return TrainerDataset(self.samples(format))

    def samples(self, format: str = "spd") -> Any:
        """This reader's samples in a trainer's format, as numpy arrays (no torch needed):
        a :class:`~kgdata.io.trainer.TrainerSamples`."""
        from kgdata.io.trainer import NEEDED, TrainerSamples

        reader = self
        if NEEDED.get(format) and set(NEEDED[format]) <= set(self.fields):
            reader = copy.copy(self)  # read only the arrays the format uses
            reader.fields, reader._pid, reader._open = tuple(NEEDED[format]), None, {}
        return TrainerSamples(reader, format)

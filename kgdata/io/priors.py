"""Categorical priors: the output of ``kgdata prior``.

Layout::

    <out>/<category>/
        model.npy          (Np, 3) float32 knowledge-guided categorical model (KGM), NOCS frame
                           (bbox centred at 0, diagonal 1, canonical orientation)
        baseline.npy       (Np, 3) float32 mean-shape baseline (mean of correspondences), NOCS
        dpm.npy            (2, Np, 3) float32 deformation probability matrix: row 0 the mean
                           delta, row 1 the sample standard deviation (n - 1), per point and axis
        deltas.npy         (n, Np, 3) float32 per-instance deltas: ``model + deltas[i]`` is
                           instance i at the model's resolution; rows in ``instances.json`` order
        dpm_stats.npy      (2, Np, 3) float64 running statistics: row 0 mean, row 1 M2 (sum of
                           squared deviations); the count is the number of instances. ``kgdata
                           prior update`` merges new instances into it (Welford / Chan)
        instances.json     {"format": "kgdata-prior-instances/1", "category", "instances":
                           [{"key", "instance", "points_sha256", "metric_diagonal"}, ...]}
        report.json        side-by-side figures of the category (see kgdata.prior.stage)
        prior.png          the KGM coloured by the DPM's std magnitude beside the baseline
                           (and the reference prior when one was given)
    <out>/mean_points_emb.npy  (6, Np, 3) float32 KGMs in SPD order (bottle, bowl, camera, can,
                           laptop, mug) for SPD/SGPA-style trainers; a category that was not
                           built is the reference prior's row when one was given, else zeros
                           (listed in report.json "mean_points_emb" "missing")
    <out>/spd/mean_points_emb.npy  (6, Np, 3) float32 the same KGMs in SPD's frame, for SPD/SGPA
                           code that reads ``assets/mean_points_emb.npy``: rows 0-4 as above
                           (SPD trains those categories in the NOCS frame), the mug row
                           body-centred as SPD's ``mug_meta`` re-aligns mugs
                           (:func:`mug_spd_frame`); rows not built come from the reference
                           prior as it is (it is in SPD's frame), else zeros
    <out>/spd/mug_meta.json  {"shift": [3], "scale": s} of the mug row: ``spd = s * (nocs +
                           shift)``, so ``nocs = spd / s - shift``
    <out>/priors.h5        all of the above in one file (below)

Frames: every file here is in kgdata's NOCS frame (bbox centred at 0, diagonal 1) except
``spd/``, whose mug row is in SPD's body-centred mug frame.
    <out>/report.json      the run report

``priors.h5``: root attributes ``format`` ("kgdata-priors/1"), ``kgdata_version``,
``options`` (JSON of the PriorConfig), ``categories`` (JSON list), ``spd_order`` (JSON list);
dataset ``/mean_points_emb`` (6, Np, 3) float32; one group per category with datasets
``model``, ``baseline``, ``dpm``, ``deltas`` (float32), ``dpm_mean``, ``dpm_m2`` (float64) and
attributes ``count`` and ``instances`` (JSON of the instances list). No timestamps are stored,
so equal content gives equal bytes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from kgdata.categories import SPD_ORDER
from kgdata.errors import InputError
from kgdata.io.atomic import atomic_path, write_json, write_npy

INSTANCES_FORMAT = "kgdata-prior-instances/1"
PRIORS_FORMAT = "kgdata-priors/1"
CATEGORY_ARRAYS = ("model.npy", "baseline.npy", "dpm.npy", "deltas.npy", "dpm_stats.npy")


@dataclass
class CategoryPrior:
    """The priors of one category.

    Attributes
    ----------
    category
        Category name.
    model, baseline
        (Np, 3) float32 KGM and mean-shape baseline, NOCS frame.
    dpm
        (2, Np, 3) float32 mean and std of the deltas.
    deltas
        (n, Np, 3) float32.
    stats_mean, stats_m2
        (Np, 3) float64 running mean and M2 of the deltas.
    instances
        n records ``{"key", "instance", "points_sha256", "metric_diagonal"}``.
    report
        The category report.
    """

    category: str
    model: np.ndarray
    baseline: np.ndarray
    dpm: np.ndarray
    deltas: np.ndarray
    stats_mean: np.ndarray
    stats_m2: np.ndarray
    instances: list[dict[str, Any]]
    report: dict[str, Any]


def points_sha256(points: np.ndarray) -> str:
    """Hash of an instance's points (what the prior saw of it)."""
    return hashlib.sha256(np.ascontiguousarray(points).tobytes()).hexdigest()


def write_category(folder: Path, prior: CategoryPrior) -> None:
    """Write one category's files; ``instances.json`` goes last as the completion marker."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "instances.json").unlink(missing_ok=True)
    write_npy(folder / "model.npy", prior.model.astype(np.float32))
    write_npy(folder / "baseline.npy", prior.baseline.astype(np.float32))
    write_npy(folder / "dpm.npy", prior.dpm.astype(np.float32))
    write_npy(folder / "deltas.npy", prior.deltas.astype(np.float32))
    write_npy(folder / "dpm_stats.npy", np.stack([prior.stats_mean, prior.stats_m2]))
    write_json(folder / "report.json", prior.report)
    write_json(folder / "instances.json", {"format": INSTANCES_FORMAT,
                                           "category": prior.category,
                                           "instances": prior.instances})


def read_category(folder: Path) -> CategoryPrior:
    """Read one category's priors.

    Raises
    ------
    InputError
        A file is missing or does not have the documented shape.
    """
    folder = Path(folder)
    try:
        listing = json.loads((folder / "instances.json").read_text("utf-8"))
        arrays = {name: np.load(folder / name, allow_pickle=False) for name in CATEGORY_ARRAYS}
        report = json.loads((folder / "report.json").read_text("utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(folder, f"not a complete category prior ({exc})") from None
    if listing.get("format") != INSTANCES_FORMAT:
        raise InputError(folder / "instances.json", f"format is not {INSTANCES_FORMAT}")
    model = arrays["model.npy"]
    n, points = len(listing["instances"]), len(model)
    expected = {"model.npy": (points, 3), "baseline.npy": (points, 3),
                "dpm.npy": (2, points, 3), "deltas.npy": (n, points, 3),
                "dpm_stats.npy": (2, points, 3)}
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise InputError(folder / name, f"expected shape {shape}, got {arrays[name].shape}")
    stats = arrays["dpm_stats.npy"]
    return CategoryPrior(listing["category"], model, arrays["baseline.npy"], arrays["dpm.npy"],
                         arrays["deltas.npy"], stats[0], stats[1], listing["instances"], report)


def list_categories(root: Path) -> list[Path]:
    """Complete category folders under ``root``, sorted."""
    return sorted(p.parent for p in Path(root).glob("*/instances.json"))


def read_reference(path: Path) -> np.ndarray:
    """A ``mean_points_emb.npy`` in SPD order: (6, Np, 3) float64.

    Raises
    ------
    InputError
        The file cannot be read or is not (6, Np, 3) finite.
    """
    try:
        stack = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(path, f"cannot be read ({exc})") from None
    if stack.ndim != 3 or stack.shape[0] != len(SPD_ORDER) or stack.shape[2] != 3 \
            or not np.isfinite(stack).all():
        raise InputError(path, f"expected finite ({len(SPD_ORDER)}, Np, 3) points in SPD order "
                         f"{', '.join(SPD_ORDER)}; got {stack.shape}")
    return stack.astype(np.float64)


def mean_points_emb(models: dict[str, np.ndarray], points: int,
                    fill: np.ndarray | None = None) -> tuple[np.ndarray, list[str]]:
    """Stack category models in SPD order.

    Parameters
    ----------
    models
        Category name -> (Np, 3) model; names outside SPD order are left out.
    points
        Np.
    fill
        (6, Np, 3) rows for categories not in ``models`` (default zeros).

    Returns
    -------
    stack
        (6, Np, 3) float32.
    missing
        SPD categories that came from ``fill``.
    """
    stack = np.zeros((len(SPD_ORDER), points, 3), np.float32)
    missing = []
    for row, name in enumerate(SPD_ORDER):
        if name in models:
            stack[row] = models[name]
        else:
            missing.append(name)
            if fill is not None:
                stack[row] = fill[row]
    return stack, missing


def mug_spd_frame(points: np.ndarray) -> tuple[np.ndarray, float]:
    """SPD's re-alignment of a mug (its ``mug_meta``), from the definition in SPD's shape
    preprocessing: the body axis is put at x = 0 by a shift along x of
    ``(min z - max z) / 2 - min x`` (the body's far side, opposite the handle at +x, goes to
    minus half the body's depth in z), then the points are scaled by ``1 / ||2 max|p|||``
    (the diagonal of the smallest origin-centred box around them).

    Parameters
    ----------
    points
        (N, 3) mug points in the NOCS frame (handle towards +x).

    Returns
    -------
    shift
        (3,) float64, ``[shift_x, 0, 0]``.
    scale
        The scale s: SPD-frame points are ``s * (points + shift)``.
    """
    points = np.asarray(points, np.float64)
    shift_x = (points[:, 2].min() - points[:, 2].max()) / 2 - points[:, 0].min()
    shift = np.array([shift_x, 0.0, 0.0])
    size = 2 * np.abs(points + shift).max(axis=0)
    return shift, float(1.0 / np.linalg.norm(size))


def spd_mean_points_emb(models: dict[str, np.ndarray], points: int,
                        fill: np.ndarray | None = None,
                        ) -> tuple[np.ndarray, list[str], dict[str, Any] | None]:
    """:func:`mean_points_emb` in SPD's frame: the mug row through :func:`mug_spd_frame`.

    ``fill`` rows (a reference prior such as SPD's own) are taken as they are: they are in
    SPD's frame already. Returns the (6, Np, 3) float32 stack, the missing categories and the
    mug row's ``{"shift", "scale"}`` (``None`` when the mug came from ``fill`` or is missing).
    """
    stack, missing = mean_points_emb(models, points, fill)
    meta = None
    if "mug" in models:
        shift, scale = mug_spd_frame(models["mug"])
        row = SPD_ORDER.index("mug")
        stack[row] = (scale * (np.asarray(models["mug"], np.float64) + shift)).astype(np.float32)
        meta = {"shift": shift.tolist(), "scale": scale}
    return stack, missing, meta


def write_priors_h5(path: Path, priors: list[CategoryPrior], stack: np.ndarray,
                    provenance: dict[str, Any]) -> None:
    """Write ``priors.h5`` atomically (layout in the module docstring).

    ``provenance`` holds ``kgdata_version`` and ``options``.
    """
    with atomic_path(path) as tmp, h5py.File(tmp, "w", track_order=False) as h5:
        h5.attrs["format"] = PRIORS_FORMAT
        h5.attrs["kgdata_version"] = provenance["kgdata_version"]
        h5.attrs["options"] = json.dumps(provenance["options"], sort_keys=True)
        h5.attrs["categories"] = json.dumps([p.category for p in priors])
        h5.attrs["spd_order"] = json.dumps(list(SPD_ORDER))
        h5.create_dataset("mean_points_emb", data=stack, track_times=False)
        for prior in priors:
            group = h5.create_group(prior.category, track_order=False)
            for name in ("model", "baseline", "dpm", "deltas"):
                group.create_dataset(name, data=getattr(prior, name).astype(np.float32),
                                     track_times=False)
            group.create_dataset("dpm_mean", data=prior.stats_mean, track_times=False)
            group.create_dataset("dpm_m2", data=prior.stats_m2, track_times=False)
            group.attrs["count"] = len(prior.instances)
            group.attrs["instances"] = json.dumps(prior.instances, sort_keys=True)


def read_priors_h5(path: Path) -> dict[str, Any]:
    """Read ``priors.h5`` back: ``{"attrs": {...}, "mean_points_emb": array, <category>:
    {dataset name: array, "count": int, "instances": list}}``."""
    with h5py.File(path, "r") as h5:
        out: dict[str, Any] = {"attrs": {k: h5.attrs[k] for k in h5.attrs},
                               "mean_points_emb": h5["mean_points_emb"][()]}
        for name in json.loads(h5.attrs["categories"]):
            group = h5[name]
            out[name] = {k: group[k][()] for k in group}
            out[name]["count"] = int(group.attrs["count"])
            out[name]["instances"] = json.loads(group.attrs["instances"])
    return out

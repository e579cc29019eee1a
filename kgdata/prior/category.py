"""One category of the prior stage: its KGM, mean-shape baseline and DPM, built or updated.

A category report (``<category>/report.json``) is a side-by-side of the three priors on the
category's own instances: per instance the Chamfer distance of the KGM, of the baseline and of
the reference prior (both directions: ``[prior->instance, instance->prior]``), the
deformation check (symmetric Chamfer of ``model`` and of ``model + delta`` to the instance),
the alignment found (scale, rotation angle, residual), and the means of all of these.
Formats: :mod:`kgdata.io.priors`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

import kgdata
from kgdata.batch.units import UnitResult
from kgdata.categories import SPD_ORDER, is_symmetric
from kgdata.config import PriorConfig
from kgdata.errors import InputError
from kgdata.geometry import chamfer_distance, nocs_normalize_points
from kgdata.io.models import MODEL_FORMAT, read_meta, read_model
from kgdata.io.priors import (
    CategoryPrior,
    points_sha256,
    read_category,
    read_reference,
    write_category,
)
from kgdata.prior.dpm import DeltaStatistics, instance_deltas
from kgdata.prior.figures import prior_figure
from kgdata.prior.kgm import KnowledgeGuidedModel
from kgdata.seeding import unit_rng
from kgdata.stages import PRIOR

STAGE = PRIOR.name
#: Largest bbox centre offset and diagonal error of an instance in the NOCS frame.
FRAME_TOLERANCE = 1e-3


@dataclass(frozen=True)
class PriorUnit:
    """One category to build (``priors_dir`` None) or update.

    Attributes
    ----------
    category
        The category name.
    folders
        Its normalised instance folders, sorted.
    out_dir
        The priors folder (``<out_dir>/<category>/`` is written).
    config
        The stage options.
    """

    category: str
    folders: tuple[Path, ...]
    out_dir: Path
    config: PriorConfig


def load_instances(category: str, folders: list[Path] | tuple[Path, ...], points: int,
                   ) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
    """Read and check the instances of one category.

    Returns
    -------
    clouds
        Per instance, (N, 3) float64 NOCS points.
    records
        Per instance, ``{"key", "instance", "points_sha256", "metric_diagonal"}``.

    Raises
    ------
    InputError
        An instance is unreadable or corrupt, of another category, not in the NOCS frame (mixed
        frames), or has fewer than ``points`` points.
    """
    clouds, records = [], []
    for folder in folders:
        try:
            cloud, record = _load_instance(category, Path(folder), points)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(Path(folder), f"malformed normalised model ({type(exc).__name__}: "
                             f"{exc}); normalise it again") from None
        clouds.append(cloud)
        records.append(record)
    return clouds, records


def _load_instance(category: str, folder: Path, points: int) -> tuple[np.ndarray, dict]:
    """One instance of :func:`load_instances` (its checks; untrusted files)."""
    if (folder / "meta.json").is_file() and (folder / "points.npy").is_file():
        if read_meta(folder) is None:
            raise InputError(folder / "meta.json", "cannot be parsed as JSON")
    if (folder / "points.npy").is_file():
        try:
            raw = np.load(folder / "points.npy", allow_pickle=False)
        except Exception:
            raw = None  # read_model names the problem
        if raw is not None and raw.dtype.kind == "f" and not np.isfinite(raw).all():
            raise InputError(folder / "points.npy", "holds NaN or infinite values")
    model = read_model(folder)
    meta = model.meta
    if meta.get("category") != category:
        raise InputError(folder / "meta.json", f"category {meta.get('category')!r} in a "
                         f"{category!r} folder")
    center, extents = (model.bbox[0] + model.bbox[1]) / 2, model.bbox[0] - model.bbox[1]
    diagonal = float(np.linalg.norm(extents))
    if (meta.get("format") != MODEL_FORMAT or np.abs(center).max() > FRAME_TOLERANCE
            or abs(diagonal - 1.0) > FRAME_TOLERANCE):
        raise InputError(folder, f"not in the NOCS frame (format {meta.get('format')!r}, "
                         f"bbox centre {np.round(center, 4).tolist()}, diagonal "
                         f"{diagonal:.4f}): instances of mixed frames; normalise every "
                         "instance with kgdata normalize")
    if len(model.points) < points:
        raise InputError(folder / "points.npy", f"has {len(model.points)} points, fewer "
                         f"than the {points} of the model (lower --points or normalise "
                         "with more --points)")
    diagonal = float(model.metric_diagonal)
    if not np.isfinite(diagonal) or diagonal <= 0:
        raise InputError(folder / "meta.json", f"metric_diagonal {diagonal}: not a positive "
                         "length")
    return model.points[:, :3].astype(np.float64), {
        "key": f"{category}/{folder.name}", "instance": folder.name,
        "points_sha256": points_sha256(model.points), "metric_diagonal": diagonal}


def read_prior(folder: Path) -> CategoryPrior:
    """:func:`~kgdata.io.priors.read_category`, treating the files as untrusted: arrays finite,
    ``report.json`` with its options, one record per instance. Raises :class:`InputError`
    naming the file and the field."""
    folder = Path(folder)
    try:
        prior = read_category(folder)
    except (KeyError, TypeError, AttributeError) as exc:
        raise InputError(folder / "instances.json", f"malformed ({type(exc).__name__}: {exc})"
                         ) from None
    for name, array in (("model.npy", prior.model), ("baseline.npy", prior.baseline),
                        ("dpm.npy", prior.dpm), ("deltas.npy", prior.deltas),
                        ("dpm_stats.npy", prior.stats_mean), ("dpm_stats.npy", prior.stats_m2)):
        if np.asarray(array).dtype.kind != "f" or not np.isfinite(array).all():
            raise InputError(folder / name, "not finite floating-point values (NaN, inf or "
                             "another type)")
    options = prior.report.get("options") if isinstance(prior.report, dict) else None
    if not isinstance(options, dict):
        raise InputError(folder / "report.json", "options: missing (rebuild with kgdata prior)")
    try:
        PriorConfig(**options)
    except (ValidationError, TypeError) as exc:
        raise InputError(folder / "report.json", f"options: not valid prior options ({exc})"
                         ) from None
    for number, record in enumerate(prior.instances):
        if not (isinstance(record, dict) and isinstance(record.get("key"), str)
                and isinstance(record.get("points_sha256"), str)):
            raise InputError(folder / "instances.json", f"instances[{number}]: needs a key and "
                             "points_sha256")
    for key in ("per_instance", "updates"):
        if not isinstance(prior.report.get(key, {} if key == "per_instance" else []),
                          dict if key == "per_instance" else list):
            raise InputError(folder / "report.json", f"{key}: malformed")
    return prior


def reference_row(config: PriorConfig, category: str) -> np.ndarray | None:
    """The reference prior of ``category`` brought to the NOCS normalisation, or ``None``."""
    if config.reference is None or category not in SPD_ORDER:
        return None
    return nocs_normalize_points(read_reference(Path(config.reference))[
        SPD_ORDER.index(category)])


def instance_rows(model: np.ndarray, baseline: np.ndarray, reference: np.ndarray | None,
                  clouds: list[np.ndarray], deltas: np.ndarray,
                  records: list[dict]) -> dict[str, dict]:
    """Per-instance side-by-side figures of the category report (see the module docstring)."""
    rows = {}
    for cloud, delta, record in zip(clouds, deltas, records, strict=True):
        row = {"kgm": chamfer_distance(model, cloud), "baseline": chamfer_distance(baseline, cloud)}
        if reference is not None:
            row["reference"] = chamfer_distance(reference, cloud)
        row["deformation"] = {"before": float(np.mean(chamfer_distance(model, cloud))),
                              "after": float(np.mean(chamfer_distance(model + delta, cloud)))}
        rows[record["key"]] = row
    return rows


def summarize(rows: dict[str, dict]) -> dict[str, Any]:
    """Means over instances of the per-instance figures."""
    values = list(rows.values())
    summary: dict[str, Any] = {}
    for name in ("kgm", "baseline", "reference"):
        if values and name in values[0]:
            pairs = np.array([v[name] for v in values])
            summary[name] = {"prior_to_instance": float(pairs[:, 0].mean()),
                             "instance_to_prior": float(pairs[:, 1].mean()),
                             "symmetric": float(pairs.mean())}
    ratios = [v["deformation"]["after"] / max(v["deformation"]["before"], 1e-12) for v in values]
    summary["deformation_ratio"] = float(np.mean(ratios)) if ratios else None
    return summary


def _finish(unit: PriorUnit, prior: CategoryPrior, reference: np.ndarray | None) -> None:
    folder = unit.out_dir / unit.category
    write_category(folder, prior)
    prior_figure(unit.category, prior.model, prior.dpm[1], prior.baseline, folder / "prior.png",
                 reference)


def build_category(unit: PriorUnit) -> UnitResult:
    """Build and write the priors of one category from all its instances."""
    config, category = unit.config, unit.category
    timings: dict[str, float] = {}
    clock = time.perf_counter()
    if len(unit.folders) < 2:
        raise InputError(unit.folders[0].parent if unit.folders else category,
                         f"category {category!r} has {len(unit.folders)} instance(s); a "
                         "categorical model needs at least 2")
    clouds, records = load_instances(category, unit.folders, config.points)
    reference = reference_row(config, category)
    timings["load"] = time.perf_counter() - clock
    clock = time.perf_counter()
    rng = unit_rng(config.seed, STAGE, category)
    estimator = KnowledgeGuidedModel(**config.estimator_params()).fit(
        clouds, is_symmetric(category), rng)
    timings["kgm"] = time.perf_counter() - clock
    clock = time.perf_counter()
    model = estimator.model_.astype(np.float64)
    deltas = instance_deltas(model, clouds)
    stats = DeltaStatistics.empty(config.points).add(deltas)
    timings["dpm"] = time.perf_counter() - clock
    rows = instance_rows(model, estimator.baseline_, reference, clouds, deltas, records)
    for row, alignment, residual in zip(rows.values(), estimator.alignments_,
                                        estimator.residuals_, strict=True):
        row["alignment"] = {"scale": alignment.scale, "rotation_deg": alignment.angle_deg,
                            "residual": residual}
    report = {
        "stage": STAGE, "category": category, "instances": len(clouds),
        "reference_instance": records[estimator.reference_index_]["key"],
        "options": config.model_dump(mode="json"), "kgdata_version": kgdata.__version__,
        "summary": summarize(rows), "per_instance": rows,
        "seconds": {k: round(v, 3) for k, v in timings.items()}, "updates": [],
    }
    if reference is not None:
        report["kgm_vs_reference"] = chamfer_distance(model, reference)
        report["baseline_vs_reference"] = chamfer_distance(estimator.baseline_, reference)
    prior = CategoryPrior(category, estimator.model_, estimator.baseline_, stats.matrix(),
                          deltas.astype(np.float32), stats.mean, stats.m2, records, report)
    _finish(unit, prior, reference)
    return UnitResult(category, "done", info={"instances": len(clouds), "timings": timings,
                                              "summary": report["summary"]})


def update_category(unit: PriorUnit) -> UnitResult:
    """Add the category's instances that its priors do not have yet; the model is kept."""
    folder = unit.out_dir / unit.category
    prior = read_prior(folder)
    config = PriorConfig(**prior.report["options"])
    known = {r["key"]: r for r in prior.instances}
    clouds, records = load_instances(unit.category, unit.folders, config.points)
    changed = [r["key"] for r in records
               if r["key"] in known and known[r["key"]]["points_sha256"] != r["points_sha256"]]
    warnings = [f"{key} changed since the priors were built; rebuild to include the change"
                for key in changed]
    fresh = {r["key"] for r in records} - set(known)
    if not fresh:
        return UnitResult(unit.category, "skipped", warnings=warnings)
    new_clouds = [c for c, r in zip(clouds, records, strict=True) if r["key"] in fresh]
    new_records = [r for r in records if r["key"] in fresh]
    clock = time.perf_counter()
    model = prior.model.astype(np.float64)
    deltas = instance_deltas(model, new_clouds)
    stats = DeltaStatistics(len(prior.instances), prior.stats_mean, prior.stats_m2).add(deltas)
    seconds = time.perf_counter() - clock
    reference = reference_row(config, unit.category)
    report = dict(prior.report)
    report["per_instance"] = {**report["per_instance"], **instance_rows(
        model, prior.baseline, reference, new_clouds, deltas, new_records)}
    report["instances"] = stats.count
    report["summary"] = summarize(report["per_instance"])
    report["updates"] = [*report["updates"], {"added": [r["key"] for r in new_records],
                                              "kgdata_version": kgdata.__version__,
                                              "seconds": round(seconds, 3)}]
    updated = CategoryPrior(unit.category, prior.model, prior.baseline, stats.matrix(),
                            np.concatenate([prior.deltas, deltas.astype(np.float32)]),
                            stats.mean, stats.m2, [*prior.instances, *new_records], report)
    _finish(unit, updated, reference)
    return UnitResult(unit.category, "done", warnings=warnings,
                      info={"added": len(new_records), "summary": report["summary"]})

"""``kgdata shard``: per-instance training samples of NOCS frames in HDF5 shards."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from kgdata.config import ShardConfig
from kgdata_cli.progress import (
    Workers,
    config_fields,
    console,
    make_config,
    report_table,
    run_with_progress,
    strict_flag,
)

#: options of ShardConfig fields: help and default from the field
option, default = config_fields(ShardConfig)


def parse_source(text: str) -> tuple[str, Path, float]:
    """``NAME=PATH[:WEIGHT]`` (weight 1 when left out) -> ``(name, path, weight)``."""
    name, sep, rest = text.partition("=")
    if not sep or not name:
        raise typer.BadParameter(f"{text!r}: give NAME=PATH[:WEIGHT]")
    path, colon, weight = rest.rpartition(":")
    if not colon:
        return name, Path(rest), 1.0
    try:
        return name, Path(path), float(weight)
    except ValueError:
        raise typer.BadParameter(f"{text!r}: weight {weight!r} is not a number") from None


def shard(
    priors: Annotated[Path, typer.Option("--priors", help="Output of kgdata prior.",
                                         show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Shard folder to write "
                                      "(<split>-<n:05d>.h5 + index.json).", show_default=False)],
    scenes_dir: Annotated[Path | None, typer.Argument(
        help="Output of kgdata render (the source named kgdata, weight 1).",
        show_default=False)] = None,
    grasps: Annotated[Path | None, typer.Option(
        "--grasps", help="Folder of <scene>/<frame>_graspness.npz (default: SCENES_DIR).")
        ] = None,
    models: Annotated[Path | None, typer.Option(
        "--models", help="Output of kgdata normalize, for a run moved or copied away from its "
        "models (default: where the labels point, else SCENES_DIR/../models).")] = None,
    source: Annotated[list[str] | None, typer.Option(
        "--source", help="Another scenes folder, NAME=PATH[:WEIGHT] (weight 1 by default; "
        "repeat it): e.g. camera=ingest/scenes:3. Samples record their source.")] = None,
    per_shard: Annotated[int, option("per_shard")] = default("per_shard"),
    crop: Annotated[int, option("crop")] = default("crop"),
    points: Annotated[int, option("points")] = default("points"),
    model_points: Annotated[int, option("model_points")] = default("model_points"),
    val_fraction: Annotated[float, option("val_fraction")] = default("val_fraction"),
    compression: Annotated[str, option("compression")] = default("compression"),
    seed: Annotated[int, option("seed")] = default("seed"),
    workers: Workers = None,
    strict: strict_flag("shard") = False,
) -> None:
    """Write one training sample per visible instance per frame into HDF5 shards.

    Each sample holds the colour crop, choose, observed points, their NOCS coordinates, pose,
    size, model points and graspness; every shard carries the category priors and DPMs. The
    exit code is 1 when any frame or shard failed.
    """
    sources = [parse_source(text) for text in source or []]
    config = make_config(ShardConfig, per_shard=per_shard, crop=crop, points=points,
                         model_points=model_points, val_fraction=val_fraction,
                         compression=compression, seed=seed)
    from kgdata.batch.executors import LocalExecutor
    from kgdata.shard.stage import run_shard

    report = run_with_progress("write shards", lambda on_start, on_result: run_shard(
        config, scenes_dir, priors, out, LocalExecutor(workers), strict=strict,
        on_start=on_start, on_result=on_result, grasps_dir=grasps,
        models_dir=models, sources=sources), out=out)
    console.print(report_table(report, f"shard → {out}"))
    counts = report["samples"]
    console.print(f"samples: {counts['train']} train, {counts['val']} val, "
                  f"{counts['left_out']} left out; {report['seconds']:.1f} s")
    console.print(f"index: {out / 'index.json'}")
    if report["failed"]:
        raise typer.Exit(1)

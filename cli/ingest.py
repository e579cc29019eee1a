"""``kgdata ingest nocs``: the released CAMERA25 / REAL275 frames into a kgdata run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from kgdata.config import IngestNocsConfig
from kgdata_cli.progress import (
    Workers,
    config_fields,
    console,
    make_config,
    report_table,
    run_with_progress,
    strict_flag,
)

app = typer.Typer(help="Read released datasets into kgdata runs.", no_args_is_help=True)

#: options of IngestNocsConfig fields: help and default from the field
option, default = config_fields(IngestNocsConfig)


@app.command("nocs")
def nocs(
    data_root: Annotated[Path, typer.Argument(
        help="NOCS's data root (CAMERA/, Real/, camera_full_depths/, gts/, obj_models/).",
        show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Run folder to write (scenes/, "
                                      "models/, report.json); outside DATA_ROOT.",
                                      show_default=False)],
    split: Annotated[list[str] | None, typer.Option(
        "--split", help="A split to read: camera/train, camera/val, real/train or real/test "
        "(repeat for several; default: all four).")] = None,
    min_pixels: Annotated[int, option("min_pixels")] = default("min_pixels"),
    max_residual: Annotated[float, option("max_residual")] = default("max_residual"),
    min_inliers: Annotated[float, option("min_inliers")] = default("min_inliers"),
    model_points: Annotated[int, option("model_points")] = default("model_points"),
    seed: Annotated[int, option("seed")] = default("seed"),
    workers: Workers = None,
    strict: strict_flag("frame") = False,
) -> None:
    """Write the released frames in kgdata's frame layout with _label.json poses.

    Poses come from NOCS's ground truth where it has one, else from a RANSAC Umeyama fit of
    the NOCS map to the depth; models from obj_models where released. Frames unchanged since
    the last run are skipped; the exit code is 1 when any frame failed.
    """
    config = make_config(IngestNocsConfig, splits=tuple(split) if split else None,
                         min_pixels=min_pixels, max_residual=max_residual,
                         min_inliers=min_inliers, model_points=model_points, seed=seed)
    from kgdata.batch.executors import LocalExecutor
    from kgdata.ingest.stage import run_ingest_nocs

    report = run_with_progress("ingest nocs", lambda on_start, on_result: run_ingest_nocs(
        config, data_root, out, LocalExecutor(workers), strict=strict, on_start=on_start,
        on_result=on_result), out=out)
    console.print(report_table(report, f"ingest nocs → {out}"))
    console.print(f"instances: {len(report['instances'])} labelled, "
                  f"{len(report['left_out'])} left out, {report['model_absent']} without a "
                  f"model; {report['seconds']:.1f} s")
    console.print(f"report: {out / 'report.json'}")
    if report["failed"]:
        raise typer.Exit(1)

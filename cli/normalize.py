"""``kgdata normalize``: raw category meshes to canonical NOCS models."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.normalize.stage import run_normalize
from kgdata_cli.progress import (
    Workers,
    config_fields,
    console,
    make_config,
    report_table,
    run_with_progress,
    strict_flag,
)

#: options of NormalizeConfig fields: help and default from the field
option, default = config_fields(NormalizeConfig)


def normalize(
    src: Annotated[Path, typer.Argument(
        help="Folder of <category>/<instance>/... (a mesh file directly under a category folder "
             "is an instance named by its stem), a category folder with --category, or one "
             "mesh file.", show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder of "
                                      "<category>/<instance>/{model.obj,bbox.txt,points.npy,"
                                      "meta.json}.", show_default=False)],
    category: Annotated[str | None, option("category")] = default("category"),
    units: Annotated[str, option("units")] = default("units"),
    orient: Annotated[str, option("orient")] = default("orient"),
    up: Annotated[str | None, option("up")] = default("up"),
    front: Annotated[str | None, option("front")] = default("front"),
    points: Annotated[int, option("points")] = default("points"),
    mesh_glob: Annotated[str | None, option("mesh_glob")] = default("mesh_glob"),
    seed: Annotated[int, option("seed")] = default("seed"),
    workers: Workers = None,
    strict: strict_flag() = False,
    figure: Annotated[bool, typer.Option(
        help="Write overview.png: three NOCS-coloured views of every model.")] = True,
) -> None:
    """Normalise meshes into the canonical NOCS frame (y up, bbox centred, diagonal 1).

    Repairs what can be repaired, detects units, orients, samples surface points, and writes a
    report. Instances unchanged since the last run are skipped; the exit code is 1 when any
    instance failed.
    """
    config = make_config(NormalizeConfig, category=category, units=units, orient=orient, up=up,
                         front=front, points=points, mesh_glob=mesh_glob, seed=seed)
    report = run_with_progress("normalize", lambda on_start, on_result: run_normalize(
        config, src, out, LocalExecutor(workers), strict=strict, on_start=on_start,
        on_result=on_result, figure=figure), out=out)
    console.print(report_table(report, f"normalize → {out}"))
    console.print(f"report: {out / 'report.json'}")
    if figure and (out / "overview.png").is_file():
        console.print(f"overview: {out / 'overview.png'}")
    if report["failed"]:
        raise typer.Exit(1)


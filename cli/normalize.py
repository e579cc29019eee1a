"""``kgdata normalize``: raw category meshes to canonical NOCS models."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from kgdata.config import NormalizeConfig
from kgdata.mesh.normalize import normalize_dataset
from kgdata_cli.progress import console, make_config, report_table, run_with_progress


def normalize(
    src: Annotated[Path, typer.Argument(
        help="Folder of <category>/<instance>/... (a mesh file directly under a category folder "
             "is an instance named by its stem), a category folder with --category, or one "
             "mesh file.", show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder of "
                                      "<category>/<instance>/{model.obj,bbox.txt,points.npy,"
                                      "meta.json}.", show_default=False)],
    category: Annotated[str | None, typer.Option(
        help="Category of every instance; SRC is then one category folder or file.")] = None,
    units: Annotated[str, typer.Option(
        help="Source units: auto (detect from the size), m, cm or mm.")] = "auto",
    orient: Annotated[str, typer.Option(
        help="auto: match canonical templates (24 axis rotations, then yaw for asymmetric "
             "categories); none: trust the source axes.")] = "auto",
    up: Annotated[str | None, typer.Option(
        help="Source axis that points up, e.g. +z (overrides --orient).")] = None,
    front: Annotated[str | None, typer.Option(
        help="Source axis that becomes canonical +x: the mug handle, camera lens or laptop "
             "user side (with --up).")] = None,
    points: Annotated[int, typer.Option(help="Surface points per instance in points.npy.")] = 2048,
    mesh_glob: Annotated[str | None, typer.Option(
        help="Merge only the instance files whose relative path matches this glob "
             "(default: ignore collision proxies, keep the most detailed alternative, merge "
             "parts).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the surface sampling.")] = 0,
    workers: Annotated[int | None, typer.Option(
        help="Worker processes (default: all CPUs).")] = None,
    strict: Annotated[bool, typer.Option(
        "--strict/--keep-going", help="Stop at the first failure instead of going on.")] = False,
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
    report = run_with_progress("normalize", lambda on_start, on_result: normalize_dataset(
        src, out, config, workers=workers, strict=strict, on_start=on_start,
        on_result=on_result, figure=figure), out=out)
    console.print(report_table(report, f"normalize → {out}"))
    console.print(f"report: {out / 'report.json'}")
    if figure and (out / "overview.png").is_file():
        console.print(f"overview: {out / 'overview.png'}")
    if report["failed"]:
        raise typer.Exit(1)


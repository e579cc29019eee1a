"""``kgdata verify``: check a NOCS-format dataset frame by frame."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from kgdata.batch.executors import LocalExecutor
from kgdata.config import VerifyConfig
from kgdata.verify.stage import run_verify
from kgdata_cli.progress import Workers, config_fields, console, make_config, run_with_progress

#: options of VerifyConfig fields: help and default from the field
option, default = config_fields(VerifyConfig)


def verify(
    root: Annotated[Path, typer.Argument(help="Dataset folder of <scene:05d>/ folders.",
                                         show_default=False)],
    min_pixels: Annotated[int, option("min_pixels")] = default("min_pixels"),
    max_rotation: Annotated[float, option("max_rotation")] = default("max_rotation"),
    max_translation: Annotated[float, option("max_translation")] = default("max_translation"),
    max_scale: Annotated[float, option("max_scale")] = default("max_scale"),
    min_iou: Annotated[float, option("min_iou")] = default("min_iou"),
    intrinsics: Annotated[str | None, option("intrinsics")] = default("intrinsics"),
    workers: Workers = None,
) -> None:
    """Check files, encodings, mask/meta/label consistency and the poses recovered from the
    NOCS map and depth (Umeyama); exit code 1 on any failure."""
    config = make_config(VerifyConfig, min_pixels=min_pixels, max_rotation=max_rotation,
                         max_translation=max_translation, max_scale=max_scale, min_iou=min_iou,
                         intrinsics=intrinsics)
    report = run_with_progress("verify", lambda on_start, on_result: run_verify(
        config, root, LocalExecutor(workers), on_start=on_start, on_result=on_result))
    table = Table(title=f"verify {root}")
    table.add_column("check")
    table.add_column("value", justify="right")
    table.add_row("frames", str(report["frames"]))
    table.add_row("[red]failed frames" if report["failed"] else "failed frames",
                  str(len(report["failed"])))
    table.add_row("instances pose-checked", str(len(report["instances"])))
    worst = report["worst"]
    if worst:
        table.add_row("worst rotation (deg)", f"{worst['rotation_deg']:.3f}")
        table.add_row("worst translation (cm)", f"{worst['translation_cm']:.3f}")
        table.add_row("worst scale error", f"{worst['scale_error']:.2%}")
        table.add_row("smallest 3D IoU", f"{worst['iou']:.3f}")
    console.print(table)
    for failure in report["failed"][:50]:
        console.print(f"[red]{failure['key']}[/]: " + "; ".join(failure["problems"]))
    if not report["ok"]:
        raise typer.Exit(1)

"""``kgdata export``: a run in the field's released layouts (CAMERA for NOCS/SPD/SGPA/DualPoseNet,
GraspNet-1Billion for graspnetAPI and GraspNet-style trainers)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from kgdata.config import GraspNetExportConfig, NocsExportConfig
from kgdata_cli.progress import config_fields, console, exit_codes, make_config

app = typer.Typer(help="Write a run in the field's released layouts (CAMERA, GraspNet-1Billion).",
                  no_args_is_help=True)

_RUN = typer.Argument(help="A kgdata run folder (scenes/, models/, priors/ ...) or a render "
                      "output folder.", show_default=False)
#: options of the export configs' fields: help and default from the field
nocs_option, nocs_default = config_fields(NocsExportConfig)
graspnet_option, graspnet_default = config_fields(GraspNetExportConfig)


def _synsets(values: list[str] | None) -> dict[str, str]:
    mapping = {}
    for value in values or []:
        category, _, synset = value.partition("=")
        if not category or not synset.isdigit() or len(synset) != 8:
            raise typer.BadParameter(f"--synset {value!r}: use CATEGORY=<8 digits>")
        mapping[category] = synset
    return mapping


def _warnings(record: dict) -> None:
    for warning in record.get("warnings", []):
        console.print(f"[yellow]warning:[/] {warning}")


@app.command("nocs")
def nocs(
    run: Annotated[Path, _RUN],
    out: Annotated[Path, typer.Option("--out", "-o", help="Data root to write (CAMERA/, "
                                      "camera_full_depths/, obj_models/ ...).",
                                      show_default=False)],
    repack: Annotated[bool, nocs_option("repack", "--repack/--no-repack")] = nocs_default(
        "repack"),
    remainder: Annotated[str, nocs_option("remainder")] = nocs_default("remainder"),
    val_fraction: Annotated[float | None, nocs_option("val_fraction")] = nocs_default(
        "val_fraction"),
    seed: Annotated[int | None, nocs_option("seed")] = nocs_default("seed"),
    link: Annotated[str, nocs_option("link")] = nocs_default("link"),
    synset: Annotated[list[str] | None, nocs_option(
        "synsets", "--synset", extra=" Give CATEGORY=SYNSET; repeatable.")] = None,
    force: Annotated[bool, nocs_option("force", "--force")] = nocs_default("force"),
) -> None:
    """Write the released CAMERA layout that NOCS, SPD, SGPA and DualPoseNet code reads:
    10 frames per folder, composed depth in camera_full_depths/, z-mirrored obj_models/,
    split lists, SPD-frame priors. Nothing is written when a check fails (exit code 2)."""
    config = make_config(NocsExportConfig, repack=repack, remainder=remainder,
                         val_fraction=val_fraction, seed=seed, link=link,
                         synsets=_synsets(synset), force=force)
    from kgdata.export.stage import run_export_nocs

    with exit_codes():
        record = run_export_nocs(config, run, out)
    for split, info in record["splits"].items():
        console.print(f"{split}: {info['frames']} frames in {info['folders']} folders, "
                      f"{len(info['models'])} models")
    console.print(f"files: {record['files']['link']} linked, {record['files']['copy']} copied; "
                  f"{len(record['dropped'])} frames dropped; {record['seconds']:.1f} s")
    _warnings(record)
    console.print(f"record: {out / 'export.json'}")


@app.command("graspnet")
def graspnet(
    run: Annotated[Path, _RUN],
    out: Annotated[Path, typer.Option("--out", "-o", help="Root to write (scenes/, models/, "
                                      "grasp_label/, collision_label/, graspness/).",
                                      show_default=False)],
    labels: Annotated[Path | None, typer.Option(
        help="Object labels of kgdata grasp objects (default: RUN/grasps).")] = None,
    graspness: Annotated[Path | None, typer.Option(
        help="Output of kgdata grasp scenes (default: RUN/graspness).")] = None,
    camera: Annotated[str, graspnet_option("camera")] = graspnet_default("camera"),
    unlabelled: Annotated[str, graspnet_option("unlabelled")] = graspnet_default("unlabelled"),
    annotations: Annotated[int, graspnet_option("annotations")] = graspnet_default(
        "annotations"),
    scale_tolerance: Annotated[float, graspnet_option("scale_tolerance")] = graspnet_default(
        "scale_tolerance"),
    any_grid: Annotated[bool, graspnet_option("any_grid", "--any-grid")] = graspnet_default(
        "any_grid"),
    link: Annotated[str, graspnet_option("link")] = graspnet_default("link"),
    force: Annotated[bool, graspnet_option("force", "--force")] = graspnet_default("force"),
) -> None:
    """Write GraspNet-1Billion's layout that graspnetAPI and GraspNet-style trainers read:
    one scene per frame (annotation 0000), models, grasp_label, collision_label, graspness.
    Nothing is written when a check fails (exit code 2)."""
    from kgdata.export.stage import run_export_graspnet

    config = make_config(GraspNetExportConfig, camera=camera, unlabelled=unlabelled, link=link,
                         annotations=annotations, scale_tolerance=scale_tolerance,
                         any_grid=any_grid, force=force)
    with exit_codes():
        record = run_export_graspnet(config, run, out, labels_dir=labels,
                                     graspness_dir=graspness)
    console.print(f"{len(record['scenes'])} scenes (one per frame), {len(record['objects'])} "
                  f"objects, grid {record['grid']}; {record['seconds']:.1f} s")
    _warnings(record)
    console.print(f"record: {out / 'export.json'}")

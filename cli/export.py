"""``kgdata export``: a run in the field's released layouts (CAMERA for NOCS/SPD/SGPA/DualPoseNet,
GraspNet-1Billion for graspnetAPI and GraspNet-style trainers)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from kgdata_cli.progress import console, exit_codes, make_config

app = typer.Typer(help="Write a run in the field's released layouts (CAMERA, GraspNet-1Billion).",
                  no_args_is_help=True)

_RUN = typer.Argument(help="A kgdata run folder (scenes/, models/, priors/ ...) or a render "
                      "output folder.", show_default=False)
_FORCE = typer.Option("--force", help="Replace OUT when it exists (once the new export is "
                      "complete).")
_LINK = typer.Option(help="hardlink the frame files where the file system allows (else copy), "
                     "or copy them.")


def _synsets(values: list[str] | None) -> dict[str, str]:
    mapping = {}
    for value in values or []:
        category, _, synset = value.partition("=")
        if not category or not synset.isdigit() or len(synset) != 8:
            raise typer.BadParameter(f"--synset {value!r}: use CATEGORY=<8 digits>")
        mapping[category] = synset
    return mapping


def _refuse_while_running(run: Path, out: Path) -> None:
    """No export of a run that a ``kgdata run`` is still writing, nor into one."""
    from kgdata.io.lock import refuse_if_running

    refuse_if_running(run)
    refuse_if_running(out)


def _warnings(record: dict) -> None:
    for warning in record.get("warnings", []):
        console.print(f"[yellow]warning:[/] {warning}")


@app.command("nocs")
def nocs(
    run: Annotated[Path, _RUN],
    out: Annotated[Path, typer.Option("--out", "-o", help="Data root to write (CAMERA/, "
                                      "camera_full_depths/, obj_models/ ...).",
                                      show_default=False)],
    repack: Annotated[bool, typer.Option(
        "--repack/--no-repack", help="Re-pack frames into folders of exactly 10 (without it, "
        "every scene must hold 10).")] = True,
    remainder: Annotated[str, typer.Option(
        help="A split whose frames are not a multiple of 10: error, or drop the last ones.")
        ] = "error",
    val_fraction: Annotated[float | None, typer.Option(
        help="Share of scenes in val (default: the run's shard split, else 0.1).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the scene split (default: the "
                                             "run's shard seed, else 0).")] = None,
    link: Annotated[str, _LINK] = "hardlink",
    synset: Annotated[list[str] | None, typer.Option(
        help="CATEGORY=SYNSET for a category outside the six NOCS ones; repeatable.")] = None,
    force: Annotated[bool, _FORCE] = False,
) -> None:
    """Write the released CAMERA layout that NOCS, SPD, SGPA and DualPoseNet code reads:
    10 frames per folder, composed depth in camera_full_depths/, z-mirrored obj_models/,
    split lists, SPD-frame priors. Nothing is written when a check fails (exit code 2)."""
    config = make_config(_nocs_config(), repack=repack, remainder=remainder,
                         val_fraction=val_fraction, seed=seed, link=link,
                         synsets=_synsets(synset), force=force)
    from kgdata.export.stage import run_export_nocs

    with exit_codes():
        _refuse_while_running(run, out)
        record = run_export_nocs(config, run, out)
    for split, info in record["splits"].items():
        console.print(f"{split}: {info['frames']} frames in {info['folders']} folders, "
                      f"{len(info['models'])} models")
    console.print(f"files: {record['files']['link']} linked, {record['files']['copy']} copied; "
                  f"{len(record['dropped'])} frames dropped; {record['seconds']:.1f} s")
    _warnings(record)
    console.print(f"record: {out / 'export.json'}")


def _nocs_config():
    from kgdata.export.nocs import NocsExportConfig

    return NocsExportConfig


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
    camera: Annotated[str, typer.Option(help="GraspNet camera folder: realsense or kinect.")
                      ] = "realsense",
    unlabelled: Annotated[str, typer.Option(
        help="An instance without grasp labels: error, or background (label 0).")] = "error",
    annotations: Annotated[int, typer.Option(
        help="Annotations per scene (the frame linked again; 256 for loaders that read "
             "GraspNet's 256 unchanged).")] = 1,
    link: Annotated[str, _LINK] = "hardlink",
    force: Annotated[bool, _FORCE] = False,
) -> None:
    """Write GraspNet-1Billion's layout that graspnetAPI and GraspNet-style trainers read:
    one scene per frame (annotation 0000), models, grasp_label, collision_label, graspness.
    Nothing is written when a check fails (exit code 2)."""
    from kgdata.export.graspnet import GraspNetExportConfig
    from kgdata.export.stage import run_export_graspnet

    config = make_config(GraspNetExportConfig, camera=camera, unlabelled=unlabelled, link=link,
                         annotations=annotations, force=force)
    with exit_codes():
        _refuse_while_running(run, out)
        record = run_export_graspnet(config, run, out, labels_dir=labels,
                                     graspness_dir=graspness)
    console.print(f"{len(record['scenes'])} scenes (one per frame), {len(record['objects'])} "
                  f"objects, grid {record['grid']}; {record['seconds']:.1f} s")
    _warnings(record)
    console.print(f"record: {out / 'export.json'}")

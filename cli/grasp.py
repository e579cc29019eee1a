"""``kgdata grasp``: GraspNet-style object labels, scene graspness, gripper configs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from kgdata.config import GraspObjectsConfig, GraspScenesConfig
from kgdata_cli.progress import (
    Workers,
    config_fields,
    console,
    exit_codes,
    make_config,
    report_table,
    run_with_progress,
    strict_flag,
)

app = typer.Typer(help="GraspNet-style grasp labels and point-wise graspness.",
                  no_args_is_help=True)
gripper_app = typer.Typer(help="Gripper configs (presets or TOML files).", no_args_is_help=True)
app.add_typer(gripper_app, name="gripper")

#: options of GraspObjectsConfig and GraspScenesConfig fields: help and default from the field
option, default = config_fields(GraspObjectsConfig)
scene_option, scene_default = config_fields(GraspScenesConfig)


def _run(title: str, out: Path, work) -> dict:
    report = run_with_progress(title, work, out=out)
    console.print(report_table(report, f"{title} → {out}"))
    return report


@app.command("objects")
def objects(
    models_dir: Annotated[Path, typer.Argument(help="Normalised models (<category>/<instance>/"
                                               "meta.json, from kgdata normalize).",
                                               show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder of <category>/"
                                      "<instance>.npz labels.", show_default=False)],
    gripper: Annotated[str, option("gripper", extra=" Presets: graspnet (GraspNet-1Billion's "
                                   "evaluation gripper), graspnet-detector (graspnet-baseline's "
                                   "collision box).")] = default("gripper"),
    views: Annotated[int, option("views")] = default("views"),
    angles: Annotated[int, option("angles")] = default("angles"),
    depths: Annotated[str, option("depths", extra=" Comma-separated.")] = ",".join(
        str(d) for d in default("depths")),
    voxel_size: Annotated[float, option("voxel_size")] = default("voxel_size"),
    collision_spacing: Annotated[float, option("collision_spacing")] = default(
        "collision_spacing"),
    block_points: Annotated[int, option("block_points")] = default("block_points"),
    seed: Annotated[int, option("seed")] = default("seed"),
    workers: Workers = None,
    strict: strict_flag() = False,
) -> None:
    """Label every model with GraspNet-1Billion's semantics: per candidate and depth, the jaws
    close from +-max_width/2 towards the line's centre (dex-net's line of action), the
    closed-form force-closure mu of the two contacts (0.1..1.0, -1 without), the width that
    clears them, and collisions of the gripper with the object (empty grasps too). Writes
    self-describing GraspNet-layout .npz files, summary.json and a picture per instance;
    unchanged instances are skipped. Exit code 1 when any failed."""
    from kgdata.batch.executors import LocalExecutor
    from kgdata.grasp.stage import run_grasp_objects

    try:
        depth_values = tuple(float(v) for v in depths.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(f"--depths {depths!r}: give numbers separated by commas") \
            from None
    config = make_config(GraspObjectsConfig, gripper=gripper, views=views, angles=angles,
                     depths=depth_values, voxel_size=voxel_size,
                     collision_spacing=collision_spacing, block_points=block_points, seed=seed)
    report = _run("grasp objects", out, lambda start, result: run_grasp_objects(
        config, models_dir, out, LocalExecutor(workers), strict=strict, on_start=start,
        on_result=result))
    rate = report["candidates_per_s"]["wall"]
    console.print("per mu (collision-free candidates): " + ", ".join(
        f"{k}: {v}" for k, v in report["per_mu"].items()))
    if rate:
        console.print(f"{report['candidates']} candidates, {rate:,.0f}/s")
    console.print(f"summary: {out / 'summary.json'}")
    if report["failed"]:
        raise typer.Exit(1)


@app.command("scenes")
def scenes(
    scenes_dir: Annotated[Path, typer.Argument(help="NOCS-format scenes (from kgdata render).",
                                               show_default=False)],
    labels: Annotated[Path, typer.Option("--labels", help="Object labels (kgdata grasp "
                                         "objects).", show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (<scene>/<frame>_"
                                      "graspness.npz, _collision.npz).", show_default=False)],
    mu_max: Annotated[float, scene_option("mu_max")] = scene_default("mu_max"),
    graspable_threshold: Annotated[float, scene_option("graspable_threshold")] = scene_default(
        "graspable_threshold"),
    gripper: Annotated[str | None, scene_option("gripper")] = scene_default("gripper"),
    collision: Annotated[str, scene_option("collision")] = scene_default("collision"),
    collision_scope: Annotated[str, scene_option("collision_scope")] = scene_default(
        "collision_scope"),
    figure: Annotated[bool, scene_option("figure")] = scene_default("figure"),
    workers: Workers = None,
    strict: strict_flag() = False,
) -> None:
    """Scene collision labels (the gripper against the other objects and the table) and
    point-wise graspness, carried onto the observed points of each instance; one unit per
    frame, finished frames are skipped. Exit code 1 when any failed."""
    from kgdata.batch.executors import LocalExecutor
    from kgdata.grasp.stage import run_grasp_scenes

    config = make_config(GraspScenesConfig, mu_max=mu_max, gripper=gripper, figure=figure,
                         graspable_threshold=graspable_threshold, collision=collision,
                         collision_scope=collision_scope)
    report = _run("grasp scenes", out, lambda start, result: run_grasp_scenes(
        config, scenes_dir, labels, out, LocalExecutor(workers), strict=strict,
        on_start=start, on_result=result))
    console.print(f"report: {out / 'report.json'}")
    if report["failed"]:
        raise typer.Exit(1)


@gripper_app.command("show")
def show(
    name: Annotated[str, typer.Argument(help="Preset name (graspnet, graspnet-detector) or "
                                        "gripper TOML file.",
                                        show_default=False)],
    picture: Annotated[Path | None, typer.Option(
        help="Where to write the picture (default: <name>.png here).")] = None,
) -> None:
    """Print a gripper's config and derived collision boxes; write a picture of it."""
    from kgdata.grasp.figures import gripper_figure
    from kgdata.grasp.gripper import describe, gripper_geometry, load_gripper

    with exit_codes():
        gripper = load_gripper(name)
        summary = describe(gripper)
        path = gripper_figure(picture or Path(f"{gripper.name}.png"), gripper_geometry(gripper))
    typer.echo(json.dumps(summary, indent=2))
    console.print(f"picture: {path}")

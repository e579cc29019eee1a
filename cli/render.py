"""``kgdata render``: CAMERA-style composite RGB-D scenes in the NOCS on-disk format."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError

from kgdata.config import validation_message
from kgdata.errors import KgdataError
from kgdata.pipeline.recipe import load_recipe, stage_config
from kgdata_cli.progress import Workers, console, report_table, run_with_progress, strict_flag


def render(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder of <scene:05d>/"
                                      "<frame:04d>_{color,depth,composed,mask,coord}.png, "
                                      "_meta.txt, _label.json.", show_default=False)],
    recipe: Annotated[Path | None, typer.Option(
        help="TOML recipe; its [render] table gives the settings (options override it).")] = None,
    models: Annotated[list[Path] | None, typer.Option(
        help="Folder of normalised models (<category>/<instance>, from kgdata normalize); "
        "repeatable.",
        show_default=False)] = None,
    backgrounds: Annotated[list[Path] | None, typer.Option(
        help="Background folder (intrinsics.json + colour/depth pairs); repeatable.",
        show_default=False)] = None,
    frames: Annotated[int | None, typer.Option(help="Frames in total.")] = None,
    frames_per_scene: Annotated[int | None, typer.Option(help="Frames per scene folder.")] = None,
    objects: Annotated[int | None, typer.Option(help="Labelled objects per scene.")] = None,
    distractors: Annotated[int | None, typer.Option(help="Distractors (class 0) per scene.")
                           ] = None,
    width: Annotated[int | None, typer.Option(help="Output width (px).")] = None,
    height: Annotated[int | None, typer.Option(help="Output height (px).")] = None,
    min_visible_px: Annotated[int | None, typer.Option(
        help="Fewest visible pixels per object.")] = None,
    depth_noise: Annotated[str | None, typer.Option(help="none or kinect.")] = None,
    seed: Annotated[int | None, typer.Option(help="Recipe seed.")] = None,
    workers: Workers = None,
    strict: strict_flag("scene") = False,
) -> None:
    """Render composite RGB-D scenes: objects on the table of real backgrounds, NOCS format.

    Scenes already rendered with the same settings are skipped and a killed scene restarts at
    its first incomplete frame, so a killed run resumes with the same bytes; the exit code is 1
    when any scene failed.
    """
    if recipe is not None and not models:
        models = _pipeline_models(recipe)
    overrides = {"models": models or None, "backgrounds": backgrounds or None, "frames": frames,
                 "frames_per_scene": frames_per_scene, "objects": objects,
                 "distractors": distractors, "width": width, "height": height,
                 "min_visible_px": min_visible_px, "depth_noise": depth_noise, "seed": seed}
    try:
        config = stage_config(recipe, "render", **overrides)
    except ValidationError as exc:
        raise typer.BadParameter(validation_message(exc)) from None
    except KgdataError as exc:
        raise typer.BadParameter(str(exc)) from None
    for warning in config.layout_warnings():
        console.print(f"[yellow]warning:[/] {warning}")
    from kgdata.batch.executors import LocalExecutor
    from kgdata.render.stage import run_render  # pyrender/EGL only when rendering

    report = run_with_progress("render scenes", lambda on_start, on_result: run_render(
        config, out, LocalExecutor(workers), strict=strict, on_start=on_start,
        on_result=on_result), out=out)
    console.print(report_table(report, f"render → {out}"))
    console.print(f"frames written: {report['frames_written']}, skipped: "
                  f"{len(report['frames_skipped'])}; {report['seconds']:.1f} s")
    for key, reason in report["backgrounds_skipped"].items():
        console.print(f"[yellow]background skipped[/] {key}: {reason}")
    console.print(f"report: {out / 'report.json'}")
    if report["failed"]:
        raise typer.Exit(1)


def _pipeline_models(recipe: Path) -> list[Path] | None:
    """The models of a pipeline recipe whose ``[render]`` table names none: its normalize
    stage's output, as ``kgdata run`` renders them; ``None`` when the recipe has no normalize
    stage (then ``RenderConfig`` names the missing field)."""
    try:
        loaded = load_recipe(recipe)
    except KgdataError:
        return None  # not a pipeline recipe, or an invalid one: RenderConfig says what is wrong
    if "normalize" not in loaded.stages or "render" not in loaded.settings:
        return None
    folders = list(loaded.settings["render"].models)
    if folders != [loaded.output("normalize")]:
        return None  # the recipe names its models: stage_config reads them
    missing = [f for f in folders if not f.is_dir()]
    if missing:
        raise typer.BadParameter(
            f"models: in {recipe} they are the normalize stage's output, {missing[0]}, which "
            f"does not exist yet: run `kgdata run {recipe}` (or `kgdata normalize`) first, or "
            "give --models")
    return folders

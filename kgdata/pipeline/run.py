"""Running a recipe: the stages in order, on one executor, under a lock, resumable.

Every stage skips the work units whose recorded input hash (``meta.json`` of a model,
``scene.json`` of a scene, the label record of an object, ...) matches its inputs and
settings, so a rerun after a kill does only what is missing or changed, and gives the same
bytes as an uninterrupted run. Two runs on one output folder are refused: the first holds an
exclusive lock on ``<out>/.kgdata.lock`` until it ends (the OS releases it when a process
dies, even by ``kill -9``).

``<out>/run.json`` records the last run: per stage its counts, failures, seconds (of them
``compile_seconds`` compiling numba kernels, 0 once cached) and where its outputs are;
``<out>/run.log`` its log; ``<out>/index.html`` the pictures it made.
"""

from __future__ import annotations

import html
import logging
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import kgdata
from kgdata.batch.runner import BatchAborted
from kgdata.errors import KgdataError
from kgdata.io.atomic import clean_temp_files, write_json, write_text
from kgdata.io.lock import run_lock
from kgdata.pipeline.recipe import Recipe
from kgdata.stages import GRASP_SCENES, NORMALIZE, SHARD, STAGES, Stage

log = logging.getLogger("kgdata.run")


class StageError(KgdataError):
    """A stage of a run stopped as a whole (its message names the stage, the file and why)."""


class _QuietFileHandler(logging.FileHandler):
    """``run.log``: a log line that cannot be written (disk full) is dropped, not printed to
    the terminal with a traceback; the error itself reaches the user."""

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 (logging's name)
        pass


def run_stage(recipe: Recipe, stage: Stage, callbacks: dict) -> dict:
    """One stage of the recipe through its entry point: its config, the outputs of the stages
    it reads (``stage.inputs``, in the entry point's order; normalize reads the recipe's
    ``src``), then its own output folder when it writes one."""
    settings = recipe.settings[stage.key]
    if stage is NORMALIZE:
        src, config = settings
        folders = [src]
    else:
        config, folders = settings, [recipe.output(key) for key in stage.inputs]
    if stage.output is not None:
        folders.append(recipe.output(stage.key))
    if stage is SHARD and GRASP_SCENES.key in recipe.stages:
        callbacks = {**callbacks, "grasps_dir": recipe.output(GRASP_SCENES.key)}
    return stage.entry_point()(config, *folders, **callbacks)


def stage_counts(report: dict) -> dict[str, int]:
    """``done``/``skipped``/``failed`` of a stage report."""
    counts = report.get("counts", {})
    return {k: int(counts.get(k, 0)) for k in ("done", "skipped", "failed")}


def run_recipe(recipe: Recipe, strict: bool = False,
               on_stage: Callable[[str], Any] | None = None,
               on_stage_done: Callable[[str, dict], Any] | None = None) -> dict:
    """Run the recipe's stages in order on the current executor; write ``run.json``.

    Parameters
    ----------
    on_stage
        Called with a stage name before it starts; it returns the stage's ``(on_start,
        on_result)`` progress callbacks, or ``None``.
    on_stage_done
        Called with the stage name and its summary when it ends.

    Returns
    -------
    The run summary (as in ``run.json``): per stage counts, failures, seconds, output folder;
    ``failed`` is the total of failed units.

    Raises
    ------
    RunLocked
        Another run holds the output folder.
    """
    out = recipe.out
    with run_lock(out):
        handler = _QuietFileHandler(out / "run.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        try:
            return _run_stages(recipe, strict, on_stage, on_stage_done)
        finally:
            log.removeHandler(handler)
            handler.close()


def _run_stages(recipe: Recipe, strict: bool, on_stage, on_stage_done) -> dict:
    summary: dict[str, Any] = {"recipe": str(recipe.path), "out": str(recipe.out),
                               "seed": recipe.seed, "kgdata_version": kgdata.__version__,
                               "stages": {}, "failed": 0}
    log.info("run %s -> %s: %s", recipe.path, recipe.out, ", ".join(recipe.stages))
    for name in recipe.stages:
        callbacks: dict[str, Any] = {"strict": strict}
        progress = on_stage(name) if on_stage else None
        if progress:
            callbacks["on_start"], callbacks["on_result"] = progress
        start = time.perf_counter()
        if name != "verify":  # what a killed or failed write left behind is no output
            for path in clean_temp_files(recipe.output(name)):
                log.info("%s: removed the temporary file %s of an interrupted write", name, path)
        try:
            report = run_stage(recipe, STAGES[name], callbacks)
        except BatchAborted:
            raise
        except KgdataError as exc:
            log.error("%s: %s", name, exc)
            _record_stage_error(recipe, summary, name, str(exc), None, start)
            raise StageError(f"stage {name}: {exc}") from None
        except Exception as exc:  # a bug: one line for the user, the whole story in the records
            trace = traceback.format_exc()
            log.error("%s: unexpected %s: %s\n%s", name, type(exc).__name__, exc, trace)
            _record_stage_error(recipe, summary, name, f"unexpected {type(exc).__name__}: {exc}",
                                trace, start)
            raise StageError(f"stage {name}: unexpected {type(exc).__name__}: {exc} (traceback "
                             f"in {recipe.out / 'run.log'} and run.json)") from None
        record = {"counts": stage_counts(report), "failed": report.get("failed", []),
                  "seconds": round(time.perf_counter() - start, 3),
                  "compile_seconds": report.get("compile_seconds", 0.0),
                  "output": str(recipe.output(name))}
        summary["stages"][name] = record
        summary["failed"] += record["counts"]["failed"]
        log.info("%s: %s in %.1f s", name, record["counts"], record["seconds"])
        for failure in record["failed"]:
            trace = failure.get("traceback") if isinstance(failure, dict) else None
            brief = {k: v for k, v in failure.items() if k != "traceback"} \
                if isinstance(failure, dict) else failure
            log.warning("%s failed: %s%s", name, brief, f"\n{trace}" if trace else "")
        try:
            write_json(recipe.out / "run.json", summary)
        except KgdataError as exc:  # a full disk after the stage: still name the stage
            log.error("%s: %s", name, exc)
            raise StageError(f"stage {name}: {exc}") from None
        if on_stage_done:
            on_stage_done(name, record)
    try:
        write_index(recipe.out, summary)
    except KgdataError as exc:
        raise StageError(f"run summary: {exc}") from None
    return summary


def _record_stage_error(recipe: Recipe, summary: dict, name: str, reason: str,
                        trace: str | None, start: float) -> None:
    """Write the stage that raised into ``run.json`` (when the disk still lets us)."""
    failure = {"key": name, "path": None, "reason": reason}
    if trace:
        failure["traceback"] = trace
    summary["stages"][name] = {"counts": {"done": 0, "skipped": 0, "failed": 1},
                               "failed": [failure],
                               "seconds": round(time.perf_counter() - start, 3),
                               "output": str(recipe.output(name)), "error": reason}
    summary["failed"] += 1
    try:
        write_json(recipe.out / "run.json", summary)
    except KgdataError as exc:
        log.error("cannot record the failure: %s", exc)


def write_index(out: Path, summary: dict, max_images: int = 24) -> Path:
    """``<out>/index.html``: the stage table and the pictures the stages made."""
    rows = "".join(
        f"<tr><td>{html.escape(name)}</td><td>{r['counts']['done']}</td>"
        f"<td>{r['counts']['skipped']}</td><td>{r['counts']['failed']}</td>"
        f"<td>{r['seconds']:.1f}</td></tr>" for name, r in summary["stages"].items())
    # stage figures, and the graspness heat maps of the first frames (not every frame's PNGs,
    # nor the models' texture images)
    pictures = sorted(p.relative_to(out) for p in out.rglob("*.png")
                      if not p.name.startswith((".", "texture_"))
                      and (not p.name[:4].isdigit() or p.name.endswith("_graspness.png")))
    figures = "".join(
        f'<figure><a href="{html.escape(str(p))}"><img src="{html.escape(str(p))}"></a>'
        f"<figcaption>{html.escape(str(p))}</figcaption></figure>" for p in pictures[:max_images])
    page = f"""<!doctype html><meta charset="utf-8"><title>kgdata run</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 10px}}img{{max-width:560px;border:1px solid #ddd}}
figure{{display:inline-block;margin:8px;vertical-align:top}}</style>
<h1>kgdata run</h1><p>recipe {html.escape(summary['recipe'])}, seed {summary['seed']},
kgdata {html.escape(summary['kgdata_version'])}</p>
<table><tr><th>stage</th><th>done</th><th>skipped</th><th>failed</th><th>seconds</th></tr>
{rows}</table><h2>What was made</h2>{figures}
"""
    write_text(out / "index.html", page)
    return out / "index.html"

"""``kgdata run``: a whole pipeline from one recipe, locally or on a Dask cluster."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from kgdata.batch.executors import (
    SCHEDULER_TIMEOUT,
    DaskExecutor,
    LocalExecutor,
    use_executor,
)
from kgdata.pipeline.recipe import load_recipe
from kgdata.pipeline.run import run_recipe
from kgdata_cli.progress import Workers, console, exit_codes, strict_flag, unit_progress


def run(
    recipe: Annotated[Path, typer.Argument(help="The recipe TOML (see recipes/).",
                                           show_default=False)],
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Output folder (overrides the recipe's 'out').")] = None,
    workers: Workers = None,
    dask_local: Annotated[int | None, typer.Option(
        min=1, help="Run on a local Dask cluster of this many worker processes.")] = None,
    scheduler: Annotated[str | None, typer.Option(
        help="Run on the Dask cluster of this scheduler, e.g. tcp://HOST:8786 (refused when "
             f"it does not answer within {SCHEDULER_TIMEOUT:g} s).")] = None,
    strict: strict_flag() = False,
    as_json: Annotated[bool, typer.Option(
        "--json", help="Print the run summary as JSON on stdout.")] = False,
) -> None:
    """Run the recipe's stages (normalize, prior, grasp_objects, render, grasp_scenes, shard,
    verify) in order. A rerun resumes: it does only what is missing or changed. Exit code 1
    when any unit failed, 2 on a bad recipe or a locked output folder."""
    if dask_local is not None and scheduler is not None:
        raise typer.BadParameter("give --dask-local or --scheduler, not both")
    with exit_codes():
        loaded = load_recipe(recipe, out)
        if scheduler is not None or dask_local is not None:
            executor = DaskExecutor(scheduler, dask_local)
            context = executor
        else:
            executor, context = LocalExecutor(workers), contextlib.nullcontext()
        with context, use_executor(executor):
            summary = _run_with_progress(loaded, strict, quiet=as_json)
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        console.print(summary_table(summary))
        for line in failure_lines(summary):
            console.print(f"[red]failed[/] {line}", markup=True, highlight=False)
        console.print(f"outputs: {loaded.out}  (run.json, run.log, index.html)")
    if summary["failed"]:
        raise typer.Exit(1)


def _run_with_progress(recipe, strict: bool, quiet: bool) -> dict:
    stack = contextlib.ExitStack()

    def on_stage(name: str):
        stack.close()
        return None if quiet else stack.enter_context(unit_progress(name))

    try:
        return run_recipe(recipe, strict=strict, on_stage=on_stage)
    finally:
        stack.close()


def failure_lines(summary: dict, limit: int = 20) -> list[str]:
    """One line per failed unit: ``stage key: reason (path)``; tracebacks stay in run.json."""
    lines = []
    for name, record in summary["stages"].items():
        for failure in record["failed"]:
            where = f" ({failure['path']})" if failure.get("path") else ""
            lines.append(f"{name} {failure.get('key')}: {failure.get('reason')}{where}")
    if len(lines) > limit:
        lines = lines[:limit] + [f"... and {len(lines) - limit} more (run.json)"]
    return lines


def summary_table(summary: dict) -> Table:
    """Stages with their counts, seconds and output folders."""
    table = Table(title=f"kgdata run → {summary['out']}")
    for column in ("stage", "done", "skipped", "failed", "seconds", "output"):
        table.add_column(column, justify="right" if column in ("done", "skipped", "failed",
                                                               "seconds") else "left")
    for name, record in summary["stages"].items():
        counts = record["counts"]
        failed = f"[red]{counts['failed']}" if counts["failed"] else "0"
        table.add_row(name, str(counts["done"]), str(counts["skipped"]), failed,
                      f"{record['seconds']:.1f}", record["output"])
    return table

"""What the commands share: progress bars, summary tables, options to configs, exit codes."""

from __future__ import annotations

import contextlib
import functools
import inspect
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from kgdata.batch.runner import BatchAborted
from kgdata.config import Config, build_config
from kgdata.errors import ConfigError, KgdataError
from kgdata.io.lock import refuse_if_running, refuse_unwritable

console = Console(stderr=True)

#: ``--workers``, as every command takes it: at least 1 (typer names the option otherwise).
Workers = Annotated[int | None, typer.Option(min=1, help="Worker processes, at least 1 "
                                             "(default: all CPUs).")]


def strict_flag(unit: str | None = None) -> Any:
    """``--strict/--keep-going``, as every batch command takes it (default: keep going), for
    work units called ``unit``: the type of the ``strict: bool`` parameter."""
    what = "failure" if unit is None else f"failed {unit}"
    return Annotated[bool, typer.Option("--strict/--keep-going",
                                        help=f"Stop at the first {what} instead of going on.")]


@contextlib.contextmanager
def unit_progress(description: str) -> Iterator[tuple]:
    """A progress bar over work units: yields ``(on_start, on_result)`` callbacks."""
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[status]}"), TimeElapsedColumn(),
                        TimeRemainingColumn(), console=console, transient=False)
    task = progress.add_task(description, total=None, status="")
    counts = {"done": 0, "skipped": 0, "failed": 0}

    def on_start(total: int) -> None:
        progress.update(task, total=total)

    def on_result(result) -> None:
        counts[result.status] += 1
        status = f"[green]{counts['done']} done[/] [dim]{counts['skipped']} skipped[/]"
        if counts["failed"]:
            status += f" [red]{counts['failed']} failed[/]"
        progress.update(task, advance=1, status=status)

    with progress:
        yield on_start, on_result


def report_table(report: dict, title: str) -> Table:
    """A one-screen summary: counts, then each failure with its reason."""
    table = Table(title=title, show_lines=False)
    table.add_column("status")
    table.add_column("count", justify="right")
    table.add_column("details", overflow="fold")
    counts = report["counts"]
    table.add_row("[green]done", str(counts["done"]), "")
    table.add_row("[dim]skipped", str(counts["skipped"]), "unchanged since the last run")
    n_warned = len(report.get("warnings", {}))
    table.add_row("[yellow]warned", str(n_warned), "see report.json 'warnings'" if n_warned else "")
    table.add_row("[red]failed", str(counts["failed"]), "")
    for failure in report["failed"]:
        table.add_row("", "", f"[red]{failure['key']}[/]: {failure['reason']}"
                      + (f" [dim]({failure['path']})[/]" if failure.get("path") else ""))
    return table


@contextlib.contextmanager
def exit_codes() -> Iterator[None]:
    """Library errors as exit codes: 1 when ``--strict`` stopped a batch, 2 for bad input or an
    output that cannot be written (an ``OSError`` the library let through is one line naming
    the file, not a traceback)."""
    try:
        yield
    except BatchAborted as exc:
        console.print(f"[red]stopped (--strict):[/] {exc}")
        raise typer.Exit(1) from None
    except KgdataError as exc:
        console.print(f"[red]error:[/] {exc}", highlight=False)
        raise typer.Exit(2) from None
    except OSError as exc:
        where = exc.filename if exc.filename is not None else "output"
        console.print(f"[red]error:[/] {where}: {exc.strerror or exc}", highlight=False)
        raise typer.Exit(2) from None


def run_with_progress(description: str, work: Callable[[Callable, Callable], dict],
                      out: Path | None = None) -> dict:
    """``work(on_start, on_result)`` under a progress bar, with :func:`exit_codes`; refused
    when ``out`` cannot be written or a ``kgdata run`` holds it or a folder above it."""
    with exit_codes():
        if out is not None:
            refuse_unwritable(out)
            refuse_if_running(out)
        with unit_progress(description) as (on_start, on_result):
            return work(on_start, on_result)


def make_config(model: type[Config], **options) -> Config:
    """A stage config from command-line options (``None`` = not given); a bad value is a
    usage error that names the option."""
    try:
        return build_config(model, options)
    except ConfigError as exc:
        raise typer.BadParameter(str(exc)) from None


@functools.cache
def field_docs(model: type[Config]) -> dict[str, str]:
    """The ``Attributes`` section of a config model's docstring: field name -> its text (one
    line, RST literals and roles unquoted). ``up, front`` entries give the text to each name."""
    lines = (inspect.getdoc(model) or "").splitlines()
    try:
        start = lines.index("Attributes") + 2  # the header and its ---- rule
    except ValueError:
        return {}
    docs: dict[str, list[str]] = {}
    names: list[str] = []
    for line in lines[start:]:
        if line and not line.startswith(" "):
            if not re.fullmatch(r"\w+(, \w+)*", line):
                break  # the next section
            names = line.split(", ")
            for name in names:
                docs[name] = []
        elif line.strip():
            for name in names:
                docs[name].append(line.strip())
    return {name: re.sub(r"(?::\w+:)?`{1,2}([^`]*)`{1,2}", r"\1", " ".join(text))
            for name, text in docs.items()}


def field_default(model: type[Config], name: str) -> Any:
    """The default of a config field: the one source of a command-line option's default."""
    return model.model_fields[name].default


def config_option(model: type[Config], name: str, *param_decls: str, extra: str = "",
                  **kwargs) -> Any:
    """A typer option whose help is the config field's documentation (plus ``extra``, for what
    only the command line has); its default is :func:`field_default`, given by the caller."""
    help_text = field_docs(model).get(name)
    if help_text is None:
        raise KeyError(f"{model.__name__}.{name} is not documented in its Attributes section")
    return typer.Option(*param_decls, help=help_text + extra, **kwargs)


def config_fields(model: type[Config]) -> tuple[Callable[..., Any], Callable[[str], Any]]:
    """``(option, default)`` for the options of one config model: ``option(name, *param_decls,
    extra="")`` is :func:`config_option`, ``default(name)`` is :func:`field_default`."""
    return functools.partial(config_option, model), functools.partial(field_default, model)

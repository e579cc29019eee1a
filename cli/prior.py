"""``kgdata prior``: categorical models (KGM), mean-shape baselines and DPMs per category.

``kgdata prior MODELS_DIR --out PRIORS_DIR`` builds; ``kgdata prior update PRIORS_DIR
MODELS_DIR`` adds new instances to the DPMs of existing priors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import click
import typer
from typer.core import TyperGroup

from kgdata.batch.executors import LocalExecutor
from kgdata.config import PriorConfig
from kgdata.prior.stage import run_prior, run_prior_update
from kgdata_cli.progress import (
    Workers,
    config_fields,
    console,
    make_config,
    report_table,
    run_with_progress,
    strict_flag,
)

#: options of PriorConfig fields: help and default from the field
option, default = config_fields(PriorConfig)


class _BuildByDefault(TyperGroup):
    """Runs ``build`` when the first argument is not a sub-command (``kgdata prior MODELS``)."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["build", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(cls=_BuildByDefault, no_args_is_help=True,
                  help="Categorical priors: KGM, mean-shape baseline and DPM per category.")

Strict = strict_flag("category")


@app.command("build")
def build(
    models_dir: Annotated[Path, typer.Argument(help="Output of kgdata normalize.",
                                               show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Priors folder to write.",
                                      show_default=False)],
    categories: Annotated[list[str] | None, option("categories", "--categories",
                                                   extra=" Repeat the option.")] = None,
    points: Annotated[int, option("points")] = default("points"),
    oversample: Annotated[int, option("oversample")] = default("oversample"),
    dimensionless: Annotated[bool, option("dimensionless")] = default("dimensionless"),
    seed: Annotated[int, option("seed")] = default("seed"),
    reference: Annotated[Path | None, option("reference")] = None,
    workers: Workers = None,
    strict: Strict = False,
) -> None:
    """Build the priors of every category (the default command).

    Per category model.npy, baseline.npy, dpm.npy, deltas.npy, report.json and prior.png; then
    mean_points_emb.npy and priors.h5. The exit code is 1 when a category failed.
    """
    config = make_config(PriorConfig, points=points, oversample=oversample,
                         dimensionless=dimensionless, seed=seed,
                         categories=tuple(categories) if categories else None,
                         reference=str(reference) if reference else None)
    _run(lambda on_start, on_result: run_prior(
        config, models_dir, out, LocalExecutor(workers), strict=strict, on_start=on_start,
        on_result=on_result), f"prior → {out}", out)


@app.command("update")
def update(
    priors_dir: Annotated[Path, typer.Argument(help="Priors folder of kgdata prior.",
                                               show_default=False)],
    models_dir: Annotated[Path, typer.Argument(help="Normalised models, old and new.",
                                               show_default=False)],
    workers: Workers = None,
    strict: Strict = False,
) -> None:
    """Add new instances to the DPMs (models unchanged; equals a rebuild with the same model)."""
    _run(lambda on_start, on_result: run_prior_update(
        models_dir, priors_dir, LocalExecutor(workers), strict=strict, on_start=on_start,
        on_result=on_result), f"prior update → {priors_dir}", priors_dir)


def _run(job, title: str, out: Path) -> None:
    report = run_with_progress("prior", job, out=out)
    console.print(report_table(report, title))
    for category, summary in report["summary"].items():
        line = " ".join(f"{name} {summary[name]['symmetric']:.4f}"
                        for name in ("kgm", "baseline", "reference") if name in summary)
        console.print(f"{category}: mean Chamfer {line}")
    console.print(f"report: {out / 'report.json'}")
    if report["failed"]:
        raise typer.Exit(1)

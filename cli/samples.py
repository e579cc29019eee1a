"""``kgdata samples``: write the procedural samples folder (meshes, background, manifest)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from kgdata.synth.samples import write_samples


def samples(
    out: Annotated[Path, typer.Option("--out", help="Folder to write (created if missing).")],
    seed: Annotated[int, typer.Option(
        help="Seed: the same seed writes byte-identical files.")] = 0,
    per_category: Annotated[int, typer.Option(
        min=1, help="Mesh instances per NOCS category.")] = 3,
) -> None:
    """Write messy sample meshes of the six NOCS categories, a tabletop RGB-D background and a
    manifest of the truth behind them."""
    manifest = write_samples(out, seed=seed, per_category=per_category)
    Console().print(f"[green]samples[/green]: {len(manifest['instances'])} meshes, "
                    f"{len(manifest['backgrounds'])} background(s), manifest → {out}")

"""Figure of one category's priors: KGM coloured by DPM std, beside baseline and reference."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from kgdata.figures import ORTHOGRAPHIC_VIEWS, nocs_colors
from kgdata.io.atomic import write_bytes


def prior_figure(category: str, model: np.ndarray, std: np.ndarray, baseline: np.ndarray,
                 out_png: Path, reference: np.ndarray | None = None) -> Path:
    """Write a PNG with one row per shape and three orthographic views per row.

    Parameters
    ----------
    model
        (Np, 3) KGM, coloured by ``|std|`` per point.
    std
        (Np, 3) DPM standard deviation.
    baseline, reference
        (M, 3) mean-shape baseline and optional reference prior, NOCS-coloured.
    """
    rows = [("KGM (colour: |DPM std|)", model), ("mean-shape baseline", baseline)]
    if reference is not None:
        rows.append(("reference prior", reference))
    magnitude = np.linalg.norm(std, axis=1)
    views = len(ORTHOGRAPHIC_VIEWS)
    figure, axes = plt.subplots(len(rows), views, figsize=(2.4 * views + 0.6, 2.4 * len(rows)),
                                squeeze=False)
    scatter = None
    for r, (title, points) in enumerate(rows):
        colors = None if r == 0 else nocs_colors(points)
        for v, (view, horizontal, vertical, sign) in enumerate(ORTHOGRAPHIC_VIEWS):
            ax = axes[r, v]
            ax.set_axis_off()
            kwargs = {"c": magnitude, "cmap": "viridis"} if r == 0 else {"c": colors}
            artist = ax.scatter(sign * points[:, horizontal], points[:, vertical], s=2,
                                linewidths=0, **kwargs)
            scatter = artist if r == 0 else scatter
            ax.set_xlim(-0.55, 0.55)
            ax.set_ylim(-0.55, 0.55) if vertical == 1 else ax.set_ylim(0.55, -0.55)
            ax.set_aspect("equal")
            ax.set_title(f"{title}\n{view}" if v == 0 else view, fontsize=7, loc="left")
    figure.colorbar(scatter, ax=axes.ravel().tolist(), shrink=0.5, label="|std| (NOCS units)")
    figure.suptitle(category, fontsize=10)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=80, metadata={"Software": None})
    plt.close(figure)
    write_bytes(out_png, buffer.getvalue())
    return Path(out_png)

"""Figures and summaries of what a stage made (PNG, written atomically)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, never a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from kgdata.io.atomic import write_bytes  # noqa: E402
from kgdata.io.models import list_models, read_model  # noqa: E402

#: Orthographic views of a NOCS point set: (title, horizontal axis, vertical axis, sign).
ORTHOGRAPHIC_VIEWS = (("front (+x right)", 0, 1, 1.0), ("side (+z left)", 2, 1, -1.0),
          ("top (+x right, +z down)", 0, 2, 1.0))


def nocs_colors(points: np.ndarray) -> np.ndarray:
    """NOCS colouring of (N, 3) canonical points: RGB = coordinates + 0.5, clipped to [0, 1]."""
    return np.clip(points + 0.5, 0.0, 1.0)


def models_overview(models_dir: Path, out_png: Path, max_models: int = 48) -> Path | None:
    """Contact sheet of normalised models: three orthographic views each, NOCS-coloured.

    One row per instance (up to ``max_models``), so a wrong up axis, an upside-down bowl or a
    handle on the wrong side is visible at a glance. Returns the path, or ``None`` when
    ``models_dir`` holds no complete model.
    """
    folders = list_models(models_dir)[:max_models]
    if not folders:
        return None
    columns = 2 * len(ORTHOGRAPHIC_VIEWS)
    rows = math.ceil(len(folders) / 2)
    figure, axes = plt.subplots(rows, columns, figsize=(2.0 * columns, 2.1 * rows),
                                squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    for index, folder in enumerate(folders):
        points = read_model(folder).points[:, :3]
        colors = nocs_colors(points)
        row, offset = divmod(index, 2)
        for view, (title, horizontal, vertical, sign) in enumerate(ORTHOGRAPHIC_VIEWS):
            ax = axes[row, offset * len(ORTHOGRAPHIC_VIEWS) + view]
            ax.scatter(sign * points[:, horizontal], points[:, vertical], c=colors, s=1.5,
                       linewidths=0)
            ax.set_xlim(-0.55, 0.55)
            ax.set_ylim(-0.55, 0.55) if vertical == 1 else ax.set_ylim(0.55, -0.55)
            ax.set_aspect("equal")
            if view == 0:
                ax.set_title(f"{folder.parent.name}/{folder.name}"[:34], fontsize=7, loc="left")
            elif index < 2:
                ax.set_title(title, fontsize=6)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=80, metadata={"Software": None})
    plt.close(figure)
    write_bytes(out_png, buffer.getvalue())
    return Path(out_png)

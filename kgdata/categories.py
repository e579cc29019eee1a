"""The NOCS object categories and what kgdata knows about each.

Ids follow NOCS: 0 background/distractor, 1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug.
``typical_diagonal`` is the metric bounding-box diagonal (m) of a typical instance; it is the
size given to meshes whose units cannot be known (ShapeNetSem, Objaverse), with a warning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Category:
    """One object category.

    Attributes
    ----------
    name
        NOCS name, e.g. ``"mug"``.
    id
        NOCS class id (1..6; 0 for categories outside NOCS).
    symmetric
        Rotationally symmetric about the canonical y axis.
    typical_diagonal
        Typical metric bounding-box diagonal in metres.
    """

    name: str
    id: int
    symmetric: bool
    typical_diagonal: float


NOCS_CATEGORIES: tuple[Category, ...] = (
    Category("bottle", 1, True, 0.25),
    Category("bowl", 2, True, 0.20),
    Category("camera", 3, False, 0.15),
    Category("can", 4, True, 0.15),
    Category("laptop", 5, False, 0.45),
    Category("mug", 6, False, 0.15),
)

#: Order of the SPD/SGPA ``mean_points_emb.npy`` stacks (NOCS ids 1..6).
SPD_ORDER: tuple[str, ...] = tuple(c.name for c in NOCS_CATEGORIES)

_BY_NAME = {c.name: c for c in NOCS_CATEGORIES}


def category(name: str) -> Category | None:
    """The NOCS category called ``name``, or ``None`` for a category outside NOCS."""
    return _BY_NAME.get(name)


def is_symmetric(name: str) -> bool:
    """Whether category ``name`` is symmetric about y (unknown categories: no)."""
    c = _BY_NAME.get(name)
    return bool(c and c.symmetric)


#: A mug's handle counts as seen when at least this many of its pixels are in view ...
HANDLE_MIN_PX = 10
#: ... that is, pixels whose NOCS x lies beyond the body's radius (the largest |z| of the body,
#: the handle pointing to +x) by this margin.
HANDLE_MARGIN = 0.02


def mug_handle_visible(nocs: np.ndarray, body_radius: float) -> bool:
    """Whether a mug's handle is seen in the (N, 3) NOCS coordinates of its visible pixels: at
    least ``HANDLE_MIN_PX`` of them beyond x = ``body_radius + HANDLE_MARGIN``. Without its
    handle in view a mug is symmetric about y (NOCS, SPD)."""
    return bool((np.asarray(nocs)[:, 0] > body_radius + HANDLE_MARGIN).sum() >= HANDLE_MIN_PX)

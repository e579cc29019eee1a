"""Detecting the length unit of a mesh from its size.

Household objects are centimetres to a metre across. For a known category the unit (m, cm or
mm) is the one that brings the bounding-box diagonal closest, on a log scale, to the category's
typical size; when even the best unit is off by more than ``MAX_SIZE_RATIO`` the mesh is in
arbitrary units (ShapeNetSem, Objaverse) and gets the typical size with a warning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from kgdata.categories import category as lookup_category

Units = Literal["m", "cm", "mm"]
UNIT_SCALE: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: A unit is accepted when it puts the diagonal within this factor of the typical size.
MAX_SIZE_RATIO = 3.0
#: Plausible metric bbox diagonals (m) for objects of a category kgdata has no size for.
PLAUSIBLE_DIAGONAL = (0.03, 2.0)


@dataclass(frozen=True)
class UnitsDecision:
    """How raw coordinates become metres.

    Attributes
    ----------
    units
        ``"m"``, ``"cm"``, ``"mm"``, or ``"arbitrary"``.
    scale
        Factor from raw coordinates to metres.
    source
        ``"given"`` (an option), ``"detected"`` (from the size), or ``"typical-size"``
        (arbitrary units: scaled to the category's typical size).
    warning
        Why the decision is uncertain, or ``None``.
    """

    units: str
    scale: float
    source: str
    warning: str | None = None


def decide_units(raw_diagonal: float, category: str, given: str = "auto") -> UnitsDecision:
    """Choose the unit of a mesh whose bounding-box diagonal is ``raw_diagonal`` raw units."""
    if given != "auto":
        return UnitsDecision(given, UNIT_SCALE[given], "given")
    known = lookup_category(category)
    if known is None:
        for units in ("m", "cm", "mm"):
            if PLAUSIBLE_DIAGONAL[0] <= raw_diagonal * UNIT_SCALE[units] <= PLAUSIBLE_DIAGONAL[1]:
                return UnitsDecision(units, UNIT_SCALE[units], "detected")
        return UnitsDecision("m", 1.0, "detected", f"no unit gives a plausible size for a "
                             f"diagonal of {raw_diagonal:.4g} raw units; kept as metres")
    typical = known.typical_diagonal
    ratios = {u: abs(math.log(raw_diagonal * s / typical)) for u, s in UNIT_SCALE.items()}
    best = min(ratios, key=ratios.get)
    if ratios[best] <= math.log(MAX_SIZE_RATIO):
        return UnitsDecision(best, UNIT_SCALE[best], "detected")
    return UnitsDecision(
        "arbitrary", typical / raw_diagonal, "typical-size",
        f"units unknown: a diagonal of {raw_diagonal:.4g} raw units is no plausible {category} "
        f"in m, cm or mm; scaled to the typical {category} diagonal of {typical} m "
        "(pass --units to set it)",
    )

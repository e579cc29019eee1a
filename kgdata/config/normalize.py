"""``kgdata normalize``'s options."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field, field_validator, model_validator

from kgdata.config.validation import StageConfig

_AXIS = re.compile(r"^[+-]?[xyz]$")


class NormalizeConfig(StageConfig):
    """Options of ``kgdata normalize``.

    Attributes
    ----------
    category
        Category of every instance (SRC is then one category folder or one file).
    units
        Source length unit, or ``auto`` to detect it from the size.
    orient
        ``auto`` matches against canonical templates (the 24 axis-aligned rotations, then yaw
        for asymmetric categories); ``none`` trusts the source axes.
    up
        Source axis that becomes canonical +y, e.g. ``+z`` (overrides ``orient``).
    front
        Source axis that becomes canonical +x: the mug handle, camera lens or laptop user side
        (with ``up``).
    points
        Surface points per instance written to ``points.npy``.
    mesh_glob
        Only merge the instance files whose relative path matches this glob (default: ignore
        collision proxies, keep the most detailed alternative, merge parts).
    seed
        Seed of the surface sampling.
    """

    category: str | None = None
    units: Literal["auto", "m", "cm", "mm"] = "auto"
    orient: Literal["none", "auto"] = "auto"
    up: str | None = None
    front: str | None = None
    points: int = Field(2048, ge=16, le=1_000_000)
    mesh_glob: str | None = None
    seed: int = Field(0, ge=0)

    @field_validator("up", "front")
    @classmethod
    def _axis(cls, value: str | None) -> str | None:
        if value is not None and not _AXIS.match(value.strip().lower()):
            raise ValueError(f"{value!r} is not an axis: use x, y or z with an optional sign")
        return None if value is None else value.strip().lower()

    @model_validator(mode="after")
    def _front_needs_up(self) -> NormalizeConfig:
        if self.front is not None and self.up is None:
            raise ValueError("front is given without up: give both")
        if self.up and self.front and self.up.lstrip("+-") == self.front.lstrip("+-"):
            raise ValueError(f"up {self.up!r} and front {self.front!r} are the same axis")
        return self

    def fingerprint(self) -> dict:
        """The options that change the output (what the resume check compares)."""
        return self.model_dump(exclude={"category"})
